"""The `vtl` command line (sim.cli.commands)."""

from sim.cli.commands import main

__all__ = ["main"]
