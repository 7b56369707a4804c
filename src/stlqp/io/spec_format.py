"""The tables of the spec format that the reader and its users share: defaults, ready models, set kinds.

Problem solved
--------------
The spec format (docs/spec-format.md) lists every default, the ready models
of ``system.model`` and the kinds of ``[sets.NAME]``; the reader
([`stlqp.io.spec`][stlqp.io.spec], [`stlqp.io.spec_sets`][stlqp.io.spec_sets]) and the command line need
the same lists. They live here once, with no dependency on the rest of the
reader, and [`stlqp.io.spec`][stlqp.io.spec] re-exports them.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

__all__ = ["DEFAULTS", "MODELS", "SET_KINDS", "T_FINAL_PAD"]

#: Every default of the spec format, by dotted key. ``simulation.t_final``
#: has no fixed value: it is the formula's last finite breakpoint (the
#: largest finite interval bound, or 0) plus `T_FINAL_PAD` seconds.
DEFAULTS: Mapping[str, Any] = MappingProxyType(
    {
        "name": "the file name without its extension",
        "description": "",
        "system.input": "u for one input, else u1, u2, ... (one per input)",
        "input_limits": "none (unbounded inputs)",
        "sets.NAME.norm_ball.p": 2,
        "spec.semantics": "continuous",
        "controller.mu": 5.0,
        "controller.gains": "tight",
        "controller.formulation": "sound",
        "controller.cbf_gain": 1.0,
        "controller.margin": 0.05,
        "controller.strict": False,
        "controller.dt": 1e-3,
        "controller.slack_weight": 1000.0,
        "controller.bridging": "auto",
        "controller.leg_gains": True,
        "controller.hocbf_gain": "cbf_gain, raised until every start is in the high-order safe set",
        "controller.prediction_margin": "half the depth of the target",
        "controller.approach_share": 0.5,
        "controller.look_ahead": "none (rows on the sets as written)",
        "controller.objective": "margin",
        "controller.deep_gain": 2.0,
        "controller.deep_spread": 0.1,
        "controller.nominal": "none (no nominal policy)",
        "controller.intersample": False,
        "controller.prune": True,
        "simulation.t_final": "last finite breakpoint of the formula + 1",
        "simulation.x0": "none (give --x0 to stlqp run)",
        "simulation.substeps": 4,
        "disturbance": "none (the plant is the model)",
        "disturbance.kind": "uniform",
        "disturbance.norm": "box",
        "disturbance.seed": 0,
        "disturbance.direction": "all ones (scaled to the bound)",
        "disturbance.robust": True,
    }
)

#: Seconds simulated after the formula's last finite breakpoint by default.
T_FINAL_PAD = 1.0

#: Ready models for ``system.model``: name -> what it is.
MODELS: Mapping[str, str] = MappingProxyType(
    {
        "single_integrator": "x' = u, any dimension (inputs: one per state)",
        "paper_scenario1": "x1' = -x2 + x1^2 + x1 u, x2' = x1 + x2 tanh(x2) + x2 u (2 states, 1 input)",
    }
)

#: The kinds of set a ``[sets.NAME]`` table may give (exactly one per set).
SET_KINDS: tuple[str, ...] = (
    "ball",
    "ellipse",
    "norm_ball",
    "box",
    "halfspace",
    "polytope",
    "expr",
    "outside",
    "all_of",
    "any_of",
)
