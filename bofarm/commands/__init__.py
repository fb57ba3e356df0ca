"""CLI command modules, one per area. Each exposes ``register(app)``.

Every module of this package is registered, in alphabetical order, so adding an area means
adding a module here and nothing else. A module adds its commands (or a sub-app) to the root
Typer app and keeps imports of heavy libraries (torch, duckdb, pybullet, zenoh) inside the
command functions.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable

import typer


def _registrars() -> list[Callable[[typer.Typer], None]]:
    out = []
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{__name__}.{info.name}")
        out.append(module.register)
    return out


REGISTRARS = _registrars()
