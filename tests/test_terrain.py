import math

import pytest

from firmware_sim.config import Terrain
from firmware_sim.terrain import GridSoil, make_terrain

from conftest import CONFIG


def reference():
    return make_terrain(Terrain(kind="grid", file=str(CONFIG / "terrain" / "reference-grid.csv")))


def test_reference_grid_matches_its_formula_at_nodes_and_between():
    t = reference()
    assert (t.nx, t.ny, t.dx, t.dy) == (51, 51, 1.0, 1.0)
    for X, Y in ((0, 0), (13, 41), (50, 50)):
        mu, fr, inside = t.soil(X, Y)
        assert inside
        assert mu == pytest.approx(0.8 + 0.15 * math.sin(X / 8) * math.cos(Y / 11), abs=1e-6)
        assert fr == pytest.approx(0.1 + 0.05 * math.cos(X / 6 + Y / 9), abs=1e-6)
    # between nodes bilinear interpolation stays within 2e-3 of the smooth field
    mu, fr, _ = t.soil(20.5, 30.5)
    assert mu == pytest.approx(0.8 + 0.15 * math.sin(20.5 / 8) * math.cos(30.5 / 11), abs=2e-3)


def test_bilinear_is_exact_on_a_bilinear_field():
    xs, ys = [0.0, 2.0, 4.0], [0.0, 1.0]
    mu = [[x + 10 * y for x in xs] for y in ys]
    g = GridSoil(xs, ys, mu, mu)
    assert g.soil(3.0, 0.25)[0] == pytest.approx(3.0 + 2.5)


def test_leaving_the_grid_is_flagged_not_a_crash():
    t = reference()
    mu, fr, inside = t.soil(-3.0, 60.0)
    assert not inside
    assert (mu, fr) == pytest.approx(t.soil(0.0, 50.0)[:2])


def test_scaling():
    t = make_terrain(Terrain(kind="constant", mu=0.8, f_r=0.1, scale_mu=0.5, scale_f_r=2.0))
    assert t.soil(1, 2) == (0.4, 0.2, True)
