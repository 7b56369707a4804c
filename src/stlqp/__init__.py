"""stlqp: controllers from spatio-temporal specifications, one small QP per step.

The method is Garg and Panagou, "Control-Lyapunov and Control-Barrier
Functions based Quadratic Program for Spatio-temporal Specifications",
IEEE CDC 2019, with the corrections listed in ``docs/method.md``.
"""

__version__ = "0.1.0"
