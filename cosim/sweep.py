"""`python -m cosim.sweep`: re-export of `cosim.app.sweep` (seed sweeps)."""

from cosim.app.sweep import main, parse_seeds, run_one, summarise, sweep

__all__ = ["main", "parse_seeds", "run_one", "summarise", "sweep"]

if __name__ == "__main__":
    raise SystemExit(main())
