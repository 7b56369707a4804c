"""The figures of ``stlqp sweep``: the robustness of every run and where the starts are; the verdict per parameter.

``robustness_hist.png``: a bar chart of the robustness of the formula (on the
exact sets) over the runs of a sweep, with the line at 0 (satisfied to its
right) and the satisfaction rate with its 95 % interval in the title; beside
it, when the starts are given, a map of the sampled starts on two state
coordinates coloured by their robustness (a region-of-satisfaction map: where
the formula holds, where it fails).

``parameters.png`` (a sweep with ``--param``): the satisfaction rate with its
95 % Wilson interval and the least robustness at each parameter point,
against the parameter's value (one parameter; several: one column each), or
as two maps over a grid of two parameters: which deadline is still feasible,
how coarse a control period may be. ``stlqp.sweep`` passes the numbers in.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from numpy.typing import ArrayLike, NDArray

__all__ = ["robustness_histogram", "parameter_figure"]


def _histogram_bins(values: NDArray[np.float64]) -> list[float] | int:
    """Bin edges that show every run, also when all robustness values (nearly) coincide.

    Matplotlib's automatic range for values that agree to 1e-11 (every run of
    scenario 2 ends at the reach margin 0.05) makes bins narrower than a pixel,
    so the bars vanish; only then is the range widened (by 1 % of the
    magnitude, at least 5e-4, on each side). The line at 0 keeps 0 in view.
    """
    if values.size == 0:
        return 10
    bins = min(60, max(10, int(np.sqrt(values.size))))
    lo, hi = float(values.min()), float(values.max())
    floor = max(1e-6 * max(abs(lo), abs(hi)), 1e-9)
    if hi - lo > floor:  # a real spread: Matplotlib's range is fine
        return bins
    half = max(0.01 * max(abs(lo), abs(hi)), 5e-4)  # all (nearly) equal: one visible bar
    return np.linspace(lo - half, hi + half, bins + 1).tolist()  # a Sequence[float], as Axes.hist is typed


def robustness_histogram(
    robustness: ArrayLike,
    spec: str,
    satisfied: int,
    samples: int,
    rate: tuple[float, float, float],
    starts: ArrayLike | None = None,
    plane: tuple[int, int] = (0, 1),
    names: tuple[str, ...] = (),
) -> Figure:
    """Histogram of the robustness of every run of a sweep.

    Parameters
    ----------
    robustness : array_like
        One value per run; non-finite values (diverged runs) are left out.
    spec : str
        Name of the spec (title; cut to 60 characters).
    satisfied, samples : int
        Runs that satisfy the formula, and all runs.
    rate : (float, float, float)
        The satisfaction rate and the low and high ends of its 95 % interval.
    starts : array_like, shape (samples, n), optional
        The sampled initial states: drawn on the coordinates ``plane`` (``x`` against the
        robustness for a 1-D state), coloured by robustness, satisfied ``o``, failed ``x``.
    plane : (int, int)
    names : tuple of str
        The state names (axis labels).

    Returns
    -------
    Figure
    """
    rob = np.asarray(robustness, dtype=float)
    X = None if starts is None else np.atleast_2d(np.asarray(starts, dtype=float))
    fig = Figure(figsize=(14, 5) if X is not None else (8, 4.5), layout="constrained")
    if X is not None:
        ax, ax_map = fig.subplots(1, 2, width_ratios=(1.0, 1.1))
        _start_map(ax_map, X, rob, plane, names)
    else:
        ax = fig.subplots()
    finite = rob[np.isfinite(rob)]
    ax.hist(finite, bins=_histogram_bins(finite), color="#4c72b0", alpha=0.85, edgecolor="white", linewidth=0.5)
    ax.axvline(0.0, color="#d62728", ls="--", label="robustness 0 (boundary)")
    ax.set_xlabel("robustness of the formula (exact sets)")
    ax.set_ylabel("runs")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    name = spec if len(spec) <= 60 else spec[:57] + "..."
    value, low, high = rate
    ax.set_title(
        f"{name}\n{satisfied}/{samples} satisfied ({100 * value:.1f} %, 95 % CI {100 * low:.1f}-{100 * high:.1f} %)",
        fontsize=10,
    )
    ax.legend()
    ax.grid(alpha=0.3)
    return fig


def _start_map(ax, X: NDArray[np.float64], rob: NDArray[np.float64], plane: tuple[int, int], names) -> None:
    """The sampled starts coloured by robustness (diverging around 0), satisfied ``o``, failed ``x``."""
    from matplotlib.colors import TwoSlopeNorm

    finite = np.isfinite(rob)
    shown = np.where(finite, rob, np.nan)
    low = float(np.nanmin(shown)) if np.any(finite) else -1.0
    high = float(np.nanmax(shown)) if np.any(finite) else 1.0
    # red below 0 and green above it, each side over its own range (a margin of 0.05 is as green as it gets)
    norm = TwoSlopeNorm(vcenter=0.0, vmin=min(low, -1e-9), vmax=max(high, 1e-9))
    a, b = plane if X.shape[1] >= 2 else (0, 0)
    xs = X[:, a]
    ys = X[:, b] if X.shape[1] >= 2 else shown
    ok = shown > 0.0
    points = None
    for mask, marker, label in ((ok, "o", "satisfied"), (~ok & finite, "x", "not satisfied")):
        if np.any(mask):
            points = ax.scatter(
                xs[mask], ys[mask], c=shown[mask], cmap="RdYlGn", norm=norm, marker=marker, s=22, label=label
            )
    if np.any(~finite):
        ax.scatter(xs[~finite], ys[~finite], color="k", marker="x", s=22, label="diverged")
    if points is not None:
        ax.figure.colorbar(points, ax=ax, label="robustness")
    ax.set_xlabel(_name(names, a))
    ax.set_ylabel(_name(names, b) if X.shape[1] >= 2 else "robustness")
    ax.set_title("sampled starts, coloured by robustness", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)


def _name(names, i: int) -> str:
    return names[i] if i < len(names) else f"x[{i}]"


def parameter_figure(
    spec: str,
    keys: Sequence[str],
    values: ArrayLike,
    rates: ArrayLike,
    least_robustness: ArrayLike,
    grid: bool = False,
) -> Figure:
    """Satisfaction rate and least robustness per parameter point (module docstring).

    Parameters
    ----------
    spec : str
        Name of the spec (title; cut to 60 characters).
    keys : sequence of str
        The parameters' keys (``controller.margin``), one per column of ``values``.
    values : array_like, shape (points, len(keys))
        The parameter values at each point.
    rates : array_like, shape (points, 3)
        Satisfaction rate and the low and high ends of its 95 % interval at each point.
    least_robustness : array_like, shape (points,)
        Smallest robustness at each point; ``-inf`` (a run diverged or failed)
        is drawn as a black ``v`` at the bottom of the panel.
    grid : bool
        The points are the full grid of the parameters' values: with two
        parameters, drawn as two maps.

    Returns
    -------
    Figure
    """
    V = np.atleast_2d(np.asarray(values, dtype=float))
    R = np.atleast_2d(np.asarray(rates, dtype=float))
    least = np.asarray(least_robustness, dtype=float)
    name = spec if len(spec) <= 60 else spec[:57] + "..."
    if grid and len(keys) == 2:
        fig = Figure(figsize=(12, 4.8), layout="constrained")
        _grid_maps(fig, keys, V, R[:, 0], least)
    else:
        fig = Figure(figsize=(max(6.5, 4.5 * len(keys)), 6.5), layout="constrained")
        axes = np.asarray(fig.subplots(2, len(keys), sharex="col", squeeze=False))
        for j, key in enumerate(keys):
            _rate_panel(axes[0, j], V[:, j], R, connect=len(keys) == 1)
            _least_panel(axes[1, j], V[:, j], least, connect=len(keys) == 1)
            axes[1, j].set_xlabel(key)
    fig.suptitle(f"{name}\nsatisfaction rate and least robustness per parameter value", fontsize=10)
    return fig


def _rate_panel(ax, x: NDArray[np.float64], R: NDArray[np.float64], connect: bool) -> None:
    """The satisfaction rate (%) with its 95 % Wilson interval as error bars."""
    order = np.argsort(x, kind="stable")
    x, R = x[order], R[order]
    err = np.vstack([R[:, 0] - R[:, 1], R[:, 2] - R[:, 0]]) * 100
    ax.errorbar(
        x,
        100 * R[:, 0],
        yerr=err,
        fmt="o-" if connect else "o",
        color="#1f77b4",
        capsize=3,
        ms=4,
        lw=1.2,
        label="satisfied (95 % interval)",
    )
    ax.set_ylim(-3, 103)
    ax.set_ylabel("runs satisfied (%)")
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)


def _least_panel(ax, x: NDArray[np.float64], least: NDArray[np.float64], connect: bool) -> None:
    """The least robustness per point, the line at 0, diverged or failed points at the bottom."""
    order = np.argsort(x, kind="stable")
    x, least = x[order], least[order]
    finite = np.isfinite(least)
    ax.axhline(0.0, color="#d62728", ls="--", lw=1, label="robustness 0")
    if np.any(finite):
        ax.plot(
            x[finite], least[finite], "s-" if connect else "s", color="#2ca02c", ms=4, lw=1.2, label="least robustness"
        )
    if np.any(~finite):
        low = float(least[finite].min()) if np.any(finite) else -1.0
        bottom = min(low, 0.0) - 0.1 * max(abs(low), 1e-3)
        ax.plot(
            x[~finite], np.full(int((~finite).sum()), bottom), "v", color="k", ms=6, label="a run diverged or failed"
        )
    ax.set_ylabel("least robustness")
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)


def _grid_maps(fig: Figure, keys: Sequence[str], V: NDArray[np.float64], rate, least) -> None:
    """Two maps over a grid of two parameters: the satisfaction rate, and the least robustness around 0."""
    from matplotlib.colors import TwoSlopeNorm

    xs, ys = np.unique(V[:, 0]), np.unique(V[:, 1])
    col = np.searchsorted(xs, V[:, 0])
    row = np.searchsorted(ys, V[:, 1])
    rate_map = np.full((len(ys), len(xs)), np.nan)
    least_map = np.full((len(ys), len(xs)), np.nan)
    rate_map[row, col] = 100 * np.asarray(rate)
    least_map[row, col] = np.where(np.isfinite(least), least, np.nan)
    finite = least_map[np.isfinite(least_map)]
    low = float(finite.min()) if finite.size else -1.0
    high = float(finite.max()) if finite.size else 1.0
    norm = TwoSlopeNorm(vcenter=0.0, vmin=min(low, -1e-9), vmax=max(high, 1e-9))
    ax_rate, ax_least = fig.subplots(1, 2)
    for ax, data, cmap, label, kw in (
        (ax_rate, rate_map, "viridis", "runs satisfied (%)", {"vmin": 0.0, "vmax": 100.0}),
        (ax_least, least_map, "RdYlGn", "least robustness (black: a run diverged or failed)", {"norm": norm}),
    ):
        ax.set_facecolor("black")  # the cells of -inf least robustness
        image = ax.imshow(data, origin="lower", aspect="auto", cmap=cmap, **kw)
        fig.colorbar(image, ax=ax, label=label)
        ax.set_xticks(range(len(xs)), [f"{v:.4g}" for v in xs], rotation=45 if len(xs) > 6 else 0)
        ax.set_yticks(range(len(ys)), [f"{v:.4g}" for v in ys])
        ax.set_xlabel(keys[0])
        ax.set_ylabel(keys[1])
        if data.size <= 144:
            for (i, j), v in np.ndenumerate(data):
                if np.isfinite(v):
                    ax.text(
                        j,
                        i,
                        f"{v:.3g}",
                        ha="center",
                        va="center",
                        fontsize=7,
                        color="white" if cmap == "viridis" and v < 50 else "black",
                    )
    ax_rate.set_title("satisfaction rate", fontsize=10)
    ax_least.set_title("least robustness", fontsize=10)
