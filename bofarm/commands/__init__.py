"""CLI command modules, one per area. Each exposes ``register(app)``.

A module adds its commands (or a sub-app) to the root Typer app. Keep imports of heavy
libraries (torch, duckdb, pybullet, zenoh) inside the command functions.
"""

from bofarm.commands import bo, farm, memory, report, sim

REGISTRARS = [farm.register, sim.register, memory.register, bo.register, report.register]
