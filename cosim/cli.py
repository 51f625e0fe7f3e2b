"""Re-export: the command line lives in `cosim.app.cli`."""

from cosim.app.cli import build_parser, main

__all__ = ["build_parser", "main"]
