"""Re-export: MSD–MAP matching lives in `cosim.swarm.matching`."""

from cosim.swarm.matching import CoverageTracker, assign, coverage_radius, match

__all__ = ["CoverageTracker", "assign", "coverage_radius", "match"]
