"""The version of stlqp (one place; ``stlqp.__version__`` and ``report.json`` read it)."""

__version__ = "0.1.0"
