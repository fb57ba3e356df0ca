"""Long-term memory in DuckDB: episodic, semantic and procedural memory, campaigns and runs.

May import ``shared`` only. Never imports zenoh, pybullet, torch, ``worker`` or ``coordinator``.
"""
