"""Every figure stlqp draws, with Matplotlib's object-oriented API (no ``pyplot``).

* [`common`][stlqp.io.figures.common]: styles, colours, sets, trajectories, input and ``h`` panels, ``save``;
* [`runs`][stlqp.io.figures.runs]: ``trajectories.png`` and ``signals.png`` of ``stlqp run``;
* [`paper`][stlqp.io.figures.paper]: the figures of ``stlqp paper``, one set per scenario;
* [`sweep`][stlqp.io.figures.sweep]: ``robustness_hist.png`` of ``stlqp sweep``;
* [`bridges`][stlqp.io.figures.bridges]: bridge chains on an existing Axes.

The applications (``stlqp.cli``, ``stlqp.paper``, ``stlqp.sweep``) pass their data in; nothing
here imports them. This package's ``__init__`` imports nothing, so Matplotlib is loaded only
when a figure module is.
"""
