"""stlqp: feedback controllers from spatio-temporal specifications, one small QP per control period.

``import stlqp as sq`` offers the names a user needs; each is loaded on first
use (PEP 562), so ``import stlqp`` stays cheap and has no side effects. The
layers behind them are drawn in ``docs/architecture.md``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from stlqp.core.version import __version__

#: Public name -> module that defines it.
_PUBLIC: dict[str, str] = {
    # sets
    "Set": "stlqp.sets.base",
    "Complement": "stlqp.sets.base",
    "Ball": "stlqp.sets.smooth",
    "Ellipse": "stlqp.sets.smooth",
    "Halfspace": "stlqp.sets.smooth",
    "Box": "stlqp.sets.nonsmooth",
    "Polytope": "stlqp.sets.nonsmooth",
    "NormBall": "stlqp.sets.nonsmooth",
    "Intersection": "stlqp.sets.nonsmooth",
    "Union": "stlqp.sets.union",
    "smooth_inner": "stlqp.sets.smoothing",
    # models and inputs
    "ControlAffine": "stlqp.models.dynamics",
    "single_integrator": "stlqp.models.dynamics",
    "InputPolytope": "stlqp.control.qp",
    # phases and the controller
    "Phase": "stlqp.data.phases",
    "KeepTask": "stlqp.data.phases",
    "ReachTask": "stlqp.data.phases",
    "reach_and_stay": "stlqp.data.phases",
    "ControllerOptions": "stlqp.control.options",
    "Controller": "stlqp.control.controller",
    "formulations": "stlqp.control.formulations",
    # formulas
    "parse": "stlqp.logic.stl",
    "robustness": "stlqp.logic.stl",
    "build_schedule": "stlqp.logic.schedule",
    "verify_run": "stlqp.logic.verify",
    # simulation
    "simulate": "stlqp.sim.simulate",
    "simulate_batch": "stlqp.sim.batch",
    "Trajectory": "stlqp.data.runs",
    # spec files and the pipeline
    "load_spec": "stlqp.io.spec",
    "build": "stlqp.pipeline",
    "run": "stlqp.pipeline",
}

#: Public names that are modules rather than objects defined in them.
_MODULES = frozenset({"formulations"})

__all__ = ["__version__", *_PUBLIC]

if TYPE_CHECKING:  # for type checkers and IDEs; at run time the names load lazily
    from stlqp.control import formulations
    from stlqp.control.controller import Controller
    from stlqp.control.options import ControllerOptions
    from stlqp.control.qp import InputPolytope
    from stlqp.data.phases import KeepTask, Phase, ReachTask, reach_and_stay
    from stlqp.data.runs import Trajectory
    from stlqp.io.spec import load_spec
    from stlqp.logic.schedule import build_schedule
    from stlqp.logic.stl import parse, robustness
    from stlqp.logic.verify import verify_run
    from stlqp.models.dynamics import ControlAffine, single_integrator
    from stlqp.pipeline import build, run
    from stlqp.sets.base import Complement, Set
    from stlqp.sets.nonsmooth import Box, Intersection, NormBall, Polytope
    from stlqp.sets.smooth import Ball, Ellipse, Halfspace
    from stlqp.sets.smoothing import smooth_inner
    from stlqp.sets.union import Union
    from stlqp.sim.batch import simulate_batch
    from stlqp.sim.simulate import simulate


def __getattr__(name: str) -> Any:
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'stlqp' has no attribute {name!r}")
    loaded = importlib.import_module(module)
    value = loaded if name in _MODULES else getattr(loaded, name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
