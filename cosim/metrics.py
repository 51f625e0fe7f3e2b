"""Re-export: the metrics live in `cosim.swarm.metrics`."""

from cosim.core.types import Sample
from cosim.swarm.metrics import (
    degrees,
    fiedler_value,
    graph_metrics,
    information_penetration,
    n_components,
    sample,
)

__all__ = [
    "Sample",
    "degrees",
    "fiedler_value",
    "graph_metrics",
    "information_penetration",
    "n_components",
    "sample",
]
