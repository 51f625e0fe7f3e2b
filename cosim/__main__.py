"""`python -m cosim` is the `cosim` command."""

from cosim.app.cli import main

raise SystemExit(main())
