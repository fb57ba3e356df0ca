"""bofarm: Bayesian optimisation farm for bin-picking parameters, with meta-learning.

The command-line entry point is :mod:`bofarm.cli` (``farm``). The subsystems live in the
top-level packages ``shared``, ``coordinator``, ``worker`` and ``memory``.
"""

from shared import __version__

__all__ = ["__version__"]
