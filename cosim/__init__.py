"""cosim: discrete-event co-simulation of MAVLink UAV access-point swarms over lossy radio.

Floors, each importing only those below it (README, "How it is built"):
`core` → `mavlink`, `swarm` → `vehicles`, `radio` → `sim` → `observe` → `app`. The
modules `cosim.params`, `cosim.flocking`, `cosim.matching`, `cosim.metrics`, `cosim.cli`
and `cosim.sweep` are thin re-exports kept for users.
"""

from cosim.core import tree as _tree

_tree.install()  # cosim.radio, cosim.vehicles, cosim.scenarios from a source tree
