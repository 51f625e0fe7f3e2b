"""The simulation: the kernel loop, the co-simulation's wiring, the MAPs' controllers."""
