"""The live floor: the simulation paced to the wall clock and its edges to the world.

Between `cosim.sim` (which never reads a clock or a socket) and `cosim.app`: the pacing
environment, the vehicles' and radio ports' UDP edges, outside vehicles and companions,
and `Served`, the co-simulation these are built into.
"""
