"""`cosim place`: each method's MAP positions, written with the paper's metrics recomputed
independently (the SPEC's matching and link strengths, networkx for the components)."""

from __future__ import annotations

import json
import math

import networkx as nx
import numpy as np
import pytest

from cosim import scenarios
from cosim.app.cli import main
from cosim.swarm.baselines import enclosing_circle

KEYS = {"method", "L", "coverage", "info_penetration", "fiedler", "components", "maps_m", "msds_m"}


@pytest.mark.parametrize("method", ["proposed", "p-median", "circle-packing"])
def test_placement_json_holds_the_positions_and_their_metrics(method, tmp_path, ref, capsys):
    out = tmp_path / method
    assert main(["place", method, "paper", "--set", "L=30", "--set", "duration_s=8",
                 "--out", str(out)]) == 0  # fmt: skip
    assert method in capsys.readouterr().out
    data = json.loads((out / "placement.json").read_text())
    assert set(data) >= KEYS and data["method"] == method and data["L"] == 30
    q, y = np.array(data["maps_m"]), np.array(data["msds_m"])
    prm = scenarios.load("paper", ["L=30"]).params
    assert q.shape == (30, 2) and y.shape == (prm.M, 2)
    served = ref.match_nearest(y, q, prm)[2]
    assert data["coverage"] == pytest.approx(served / prm.M, abs=1e-12)
    deg = ref.degrees_from_positions(q, prm.r)
    assert data["info_penetration"] == pytest.approx(float(np.mean(1 - 1 / (1 + deg))))
    g = nx.Graph()
    g.add_nodes_from(range(30))
    g.add_edges_from((i, j) for i in range(30) for j in range(i + 1, 30)
                     if ref.link(math.hypot(*(q[i] - q[j])), prm) > 0)  # fmt: skip
    assert data["components"] == nx.number_connected_components(g)
    assert (out / "placement.png").stat().st_size > 20_000


def test_circle_packing_sits_in_the_msds_enclosing_circle(tmp_path, capsys):
    assert main(["place", "circle-packing", "paper", "--set", "L=60", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "placement.json").read_text())
    q, y = np.array(data["maps_m"]), np.array(data["msds_m"])
    c, R = enclosing_circle(y)
    d = np.hypot(*(q - c).T)
    gaps = np.hypot(*(q[:, None] - q[None, :]).transpose(2, 0, 1)) + np.eye(len(q)) * 1e9
    spacing = gaps.min()
    assert d.max() <= R - spacing / 2 + 1e-6  # each circle of radius s/2 inside
    assert np.all(np.abs(gaps.min(axis=1) - spacing) < 1e-6)  # a hexagonal lattice


def test_p_median_covers_more_than_the_packing_with_few_maps(tmp_path):
    """method.md §12's comparison in one point: with 20 MAPs p-median covers far more MSDs
    than circle packing (the paper: full coverage with ~20 vs > 100)."""
    cov = {}
    for method in ("p-median", "circle-packing"):
        argv = ["place", method, "paper", "--set", "L=20", "--out", str(tmp_path / method)]
        assert main(argv) == 0
        cov[method] = json.loads((tmp_path / method / "placement.json").read_text())["coverage"]
    assert cov["p-median"] > cov["circle-packing"] + 0.2, cov


def test_unknown_method_is_one_line(capsys):
    assert main(["place", "voronoi", "paper"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "voronoi" in err and "p-median" in err
