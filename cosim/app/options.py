"""The flags several entry points share (`cosim` and `python -m cosim.sweep`), defined once."""

from __future__ import annotations

import argparse

from cosim.app.modes import DEFAULT_MODE, MODES

OVERRIDES_HELP = "override a scenario key (value in TOML syntax); repeatable"


def add_overrides(parser: argparse.ArgumentParser, help_text: str = OVERRIDES_HELP) -> None:
    """The repeatable `--set KEY=VALUE` of every command that loads a scenario."""
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help=help_text)  # fmt: skip


def add_mode(parser: argparse.ArgumentParser) -> None:
    """`--mode`, the co-simulation by default, as every entry point has it."""
    parser.add_argument(
        "--mode", choices=sorted(MODES), default=DEFAULT_MODE,
        help="cosim: MAVLink vehicles, radio and controllers on one simpy clock (default); "
        "kernel: the paper's bare synchronous loop",
    )  # fmt: skip
