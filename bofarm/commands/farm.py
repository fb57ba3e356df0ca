"""CLI commands of the farm area."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add this area's commands to the root app."""

    @app.command()
    def info() -> None:
        """Show the installed version and which optional parts are available."""
        import importlib.util

        from rich.console import Console
        from rich.table import Table

        from shared import __version__

        table = Table(title=f"bofarm {__version__}")
        table.add_column("component")
        table.add_column("needs")
        table.add_column("available")
        for comp, mod in [
            ("transport", "zenoh"),
            ("simulator (worker)", "pybullet"),
            ("memory (coordinator)", "duckdb"),
            ("BO engine (coordinator)", "cmaes"),
            ("similarity (coordinator)", "torch"),
            ("reports (coordinator)", "matplotlib"),
        ]:
            ok = importlib.util.find_spec(mod) is not None
            table.add_row(comp, mod, "[green]yes[/]" if ok else "[red]no[/]")
        Console().print(table)
