"""The worker side: evaluators (the headless PyBullet bin-picking simulator by default) and the
Zenoh worker process.

May import ``shared`` only. Never imports torch, duckdb, ``memory`` or ``coordinator``.
"""
