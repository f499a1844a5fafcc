"""engine.discretize: the grain-aligned square grid, which nodes are particles, edge particles, and
mass conservation, for random polygons and grains."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import geom_of, pattern, rect, star_pieces
from engine.discretize import discretize_piece, grain_frame

CELLS = st.sampled_from([0.7, 1.0, 1.5, 2.0])  # cm


def _grid_of(pc: dict, cell_cm: float):
    g = geom_of(pattern([pc], cell_size=cell_cm))
    pg = g.pieces[0]
    return pg, discretize_piece(pg)


@settings(max_examples=30)
@given(st.floats(-360.0, 360.0))
def test_grain_frame_is_orthonormal_right_handed(deg):
    F = grain_frame(math.radians(deg))
    assert np.allclose(F.T @ F, np.eye(2), atol=1e-12)
    assert np.linalg.det(F) == pytest.approx(1.0)
    assert np.allclose(F[:, 1], [math.cos(math.radians(deg)), math.sin(math.radians(deg))])


def test_default_grain_is_axis_aligned():
    assert np.allclose(grain_frame(math.pi / 2), np.eye(2), atol=1e-15)


@settings(max_examples=25)
@given(star_pieces(), CELLS)
def test_grid_square_and_grain_aligned(pc, cell_cm):
    pg, grid = _grid_of(pc, cell_cm)
    b = pg.cell
    warp = np.array([math.cos(pg.grain), math.sin(pg.grain)])
    weft = np.array([warp[1], -warp[0]])
    uv = grid.uv
    ny, nx = grid.shape
    assert uv.shape == (ny, nx, 2) and grid.area.shape == (ny, nx)
    if nx > 1:  # along a row: one weft step of length b
        assert np.allclose(uv[:, 1:] - uv[:, :-1], b * weft, atol=1e-12)
    if ny > 1:  # along a column: one warp step of length b
        assert np.allclose(uv[1:] - uv[:-1], b * warp, atol=1e-12)
    assert grid.cell == b


@settings(max_examples=25)
@given(star_pieces(), CELLS)
def test_particles_are_the_nodes_inside(pc, cell_cm):
    """A node is a particle iff it is inside the outline (nodes within 1 nm of it count as inside);
    checked in the piece plane, independently of the grain frame."""
    pg, grid = _grid_of(pc, cell_cm)
    poly = pg.polygon
    uv = grid.uv.reshape(-1, 2)
    pts = shapely.points(uv)
    inside = shapely.contains_xy(poly, uv[:, 0], uv[:, 1])
    d = shapely.distance(poly.exterior, pts)
    m = grid.mask.reshape(-1)
    assert m[inside & (d > 1e-8)].all()
    assert not m[~inside & (d > 1e-8)].any()
    # the grid spans the piece: every outline vertex (even an acute corner) has a particle nearby
    far = shapely.distance(shapely.MultiPoint(uv[m]), shapely.points(poly.exterior.coords))
    assert far.max() <= 3 * pg.cell


@settings(max_examples=25)
@given(star_pieces(), CELLS, st.sampled_from([0.05, 0.15, 0.3]))
def test_mass_conservation(pc, cell_cm, density):
    """Sum of particle areas x areal density = density x polygon area (exactly, 1e-9 relative)."""
    pg, grid = _grid_of(pc, cell_cm)
    assert (grid.area >= 0).all()
    assert (grid.area[~grid.mask] == 0).all()
    assert (grid.area[grid.mask] > 0).all()
    mass = (grid.area * density).sum()
    assert mass == pytest.approx(density * pg.polygon.area, rel=1e-9)
    # particles whose dual square lies inside the piece and whose 8 neighbours are all particles
    # (so no outside node hands them its area) carry exactly b^2: no stray rescaling
    b, h = pg.cell, pg.cell / 2
    m = np.pad(grid.mask, 1)
    ny, nx = grid.shape
    all8 = np.ones((ny, nx), dtype=bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            all8 &= m[1 + di:1 + di + ny, 1 + dj:1 + dj + nx]
    uv = grid.uv[all8]
    corners = np.array([[-h, -h], [h, -h], [h, h], [-h, h]]) @ grid.frame.T
    boxes = shapely.polygons(uv[:, None, :] + corners[None])
    full = shapely.contains(pg.polygon.buffer(-1e-9), boxes)
    assert full.sum() > 0
    assert np.allclose(grid.area[all8][full], b * b, rtol=1e-9, atol=0)


@settings(max_examples=12)
@given(star_pieces(), CELLS)
def test_edge_particles_have_a_missing_4_neighbour(pc, cell_cm):
    _, grid = _grid_of(pc, cell_cm)
    m = grid.mask
    ny, nx = m.shape
    edge = grid.edge()
    for i in range(ny):
        for j in range(nx):
            if not m[i, j]:
                assert not edge[i, j]
                continue
            nb = [(i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)]
            missing = any(not (0 <= a < ny and 0 <= c < nx and m[a, c]) for a, c in nb)
            assert edge[i, j] == missing, (i, j)


def test_rectangle_grid_aligned_nodes_on_outline():
    pg, grid = _grid_of(rect("r", 40, 60), 1.0)
    assert grid.shape == (61, 41)
    assert grid.mask.all()
    assert np.allclose(grid.uv[0, 0], [0, 0]) and np.allclose(grid.uv[-1, -1], [0.4, 0.6])
    # corner particles carry b^2/4, edge ones b^2/2, interior ones b^2
    b2 = 1e-4
    assert grid.area[0, 0] == pytest.approx(b2 / 4)
    assert grid.area[0, 5] == pytest.approx(b2 / 2)
    assert grid.area[5, 5] == pytest.approx(b2)
    e = grid.edge()
    assert e.sum() == 2 * (61 + 41) - 4
    assert not e[1:-1, 1:-1].any()


def test_rotated_grain_rectangle():
    pg, grid = _grid_of(rect("r", 40, 60, grain_deg=0), 1.0)  # warp along +u: rows run along v
    assert grid.shape == (41, 61)
    assert grid.mask.all()


def test_grid_is_centred_when_size_is_not_a_multiple_of_b():
    pg, grid = _grid_of(rect("r", 40.5, 60), 1.0)
    assert grid.shape == (61, 41)
    assert grid.uv[0, 0, 0] == pytest.approx(0.0025)
    assert grid.uv[0, -1, 0] == pytest.approx(0.4025)


def test_piece_smaller_than_a_cell():
    # a thin inverted V, 1 cm wide: the grid's only nodes, (0, 0.475) and (1, 0.475), are outside
    pc = {"name": "crumb", "outline": [[0, 0], [0.1, 0], [0.5, 0.8], [0.9, 0], [1.0, 0], [0.5, 0.95]]}
    g = geom_of(pattern([pc], cell_size=1.0))
    with pytest.raises(ValueError, match="crumb"):
        discretize_piece(g.pieces[0])
