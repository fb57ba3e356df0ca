"""Code both sides of the farm share: errors, the search space, wire messages, result types.

Import rule: ``shared`` imports no other bofarm package (not ``coordinator``, ``worker``,
``memory`` or ``bofarm``) and no heavy optional dependency (torch, duckdb, pybullet).
"""

__version__ = "0.1.0"
