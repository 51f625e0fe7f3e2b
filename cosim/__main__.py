"""`python -m cosim` is the `cosim` command."""

from cosim.app.cli import main

if __name__ == "__main__":  # not when a spawned worker imports the main module
    raise SystemExit(main())
