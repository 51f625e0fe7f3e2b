"""The one colour palette of the figures (matplotlib, hex) and the rerun recording (RGB).

Every colour is written once, as 8-bit RGB; `hex_color` gives the figures' form of it.
The values read on the rerun viewer's dark background, and on the figures' white one
(where MAP markers carry a black edge).
"""

from __future__ import annotations

RGB = tuple[int, int, int]
RGBA = tuple[int, int, int, int]


def hex_color(rgb: RGB) -> str:
    """'#rrggbb' of an RGB colour, as matplotlib takes it."""
    return "#{:02x}{:02x}{:02x}".format(*rgb)


# ---------------------------------------------------------------- what a sample shows

SERVED_MSD: RGB = (90, 170, 255)
UNSERVED_MSD: RGB = (255, 80, 60)
MAP_ALIVE: RGB = (60, 220, 110)
MAP_OVER_CAPACITY: RGB = (255, 200, 40)
MAP_FAILED: RGB = (140, 140, 140)
MAP_TAKEN_OVER: RGB = (80, 140, 255)  # flown by a MAVLink client or a mission (`cosim serve`)
CENTER: RGB = (230, 60, 230)
HELD_CENTER: RGBA = (230, 60, 230, 70)  # a MAP's own centres: the true centres' magenta, faint
COVERAGE_RING: RGB = (40, 105, 60)
FIGURE_LINK: RGB = (48, 48, 48)  # the figures' links (their width shows a_ij)
EVENT_MARK: RGB = (214, 39, 40)  # failure lines and jamming spans in the figures
GRID: RGBA = (90, 90, 90, 120)  # the rerun viewer's ground grid

#: link strength a_ij: 0 → dim slate, 1 → bright cyan
STRENGTH_RAMP: tuple[tuple[float, RGB], ...] = ((0.0, (50, 70, 90)), (1.0, (120, 255, 255)))
#: measured delivery ratio: 0 → red, ½ → amber, 1 → green
DELIVERY_RAMP: tuple[tuple[float, RGB], ...] = (
    (0.0, (230, 40, 40)),
    (0.5, (250, 190, 30)),
    (1.0, (40, 210, 90)),
)
NO_DELIVERY: RGBA = (110, 110, 110, 255)  # no beacon sent over the link in the window

# ---------------------------------------------------------------- metric series

SERIES: dict[str, RGB] = {
    "coverage": (31, 119, 180),
    "info_penetration": (255, 127, 14),
    "radio_pdr": (44, 160, 44),
    "fiedler": (148, 103, 189),
    "alive_maps": (140, 140, 140),
    "components": (214, 39, 40),
    "beacons_per_s": (23, 190, 207),
    "center_error_m": (230, 60, 230),  # the centres' magenta
    "center_error_max_m": (150, 40, 150),
    "center_disagreement_m": (188, 189, 34),
    "consensus_bytes_per_s": (23, 190, 207),  # the beacons' colour: it rides on them
}

# ---------------------------------------------------------------- the reproduction's figures

#: the placement methods compared (`cosim reproduce`, `cosim place`)
METHODS: dict[str, RGB] = {
    "proposed": (26, 152, 80),
    "p-median": (215, 48, 39),
    "circle-packing": (69, 117, 180),
}
TARGETED_FAILURE: RGB = (215, 48, 39)  # the targeted-failure curves
FAILURE_TIME: RGB = (127, 127, 127)  # the line at the failure instant
#: the failure fractions of the resilience figures: a hue each (Okabe–Ito, colour-blind
#: safe), apart from TARGETED_FAILURE's red; no failure in dark grey
FAILURE_FRACTIONS: dict[float, RGB] = {
    0.0: (60, 60, 60),
    0.1: (0, 114, 178),
    0.2: (0, 158, 115),
    0.3: (230, 159, 0),
    0.4: (204, 121, 167),
}
#: the method's variants (pair_force readings, co-simulated, consensus centres): a hue
#: each, apart from METHODS' red and blue (the proposed method's green kept), as they
#: share the comparison figures with the baselines
VARIANTS: dict[str, RGB] = {
    "repulsive": (26, 152, 80),
    "lattice": (230, 159, 0),
    "cosim": (117, 112, 179),
    "consensus": (140, 81, 10),
}
#: the ground-outage experiment's centre settings
CENTER_SETTINGS: dict[str, RGB] = {
    "ground": (33, 102, 172),
    "ground-outage": (244, 109, 67),
    "consensus": (1, 133, 113),
}
