"""Re-export: the control law lives in `cosim.swarm.law` (one implementation)."""

from cosim.swarm.grid import PairTracker, neighbor_pairs
from cosim.swarm.law import (
    bump,
    control_input,
    link_strength,
    load_term,
    pair_force,
    pair_strength,
    phi,
    sigma_norm,
    zoh_step,
)

__all__ = [
    "PairTracker",
    "bump",
    "control_input",
    "link_strength",
    "load_term",
    "neighbor_pairs",
    "pair_force",
    "pair_strength",
    "phi",
    "sigma_norm",
    "zoh_step",
]
