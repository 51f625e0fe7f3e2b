"""Errors that reach the user as one line (the CLI turns them into exit code 2)."""

from __future__ import annotations


class ScenarioError(ValueError):
    """A scenario, flag or value that cannot be run; the message is one line for the user."""
