"""engine.discretize: the grain-aligned square grid, which nodes are particles, edge particles, and
mass conservation, for random polygons and grains."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import errors_of, geom_of, pattern, rect, seam, side, star_pieces
from engine.discretize import LINK_STEPS, discretize_piece, grain_frame, linked_layers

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
    # every node inside is a particle, but a node linked to fewer than 2 others (a corner tip whose
    # grid links all leave the piece) is none
    linked = _inside_links(pg, dataclasses.replace(grid, mask=np.where(
        shapely.intersects_xy(pg.polygon.buffer(1e-9), grid.uv[..., 0], grid.uv[..., 1]), True, False)))
    deg = linked.sum(axis=0)
    for k, (di, dj) in enumerate(LINK_STEPS):
        deg[max(di, 0):, max(dj, 0):deg.shape[1] + min(dj, 0)] += linked[k][:deg.shape[0] - max(di, 0),
                                                                             max(-dj, 0):deg.shape[1] - max(dj, 0)]
    crumb = (deg.reshape(-1) <= 1) & ~m
    assert m[inside & (d > 1e-8) & ~crumb].all()
    assert not m[~inside & (d > 1e-8)].any()
    # the grid spans the piece: every outline vertex (even an acute corner) has a particle nearby
    far = shapely.distance(shapely.MultiPoint(uv[m]), shapely.points(poly.exterior.coords))
    assert far.max() <= 3 * pg.cell


@settings(max_examples=20)
@given(st.integers(5, 9), st.floats(0.3, 0.9), st.floats(0.004, 0.03), st.floats(0.0, 1.0))
def test_dual_areas_equal_clipping_every_square(n, inner, b, shift):
    """Only the squares the outline crosses are clipped; the result equals clipping every node's
    square by the piece (the definition), bit for bit, orphans and rescaling included."""
    from engine.discretize import _dual_areas
    t = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    r = np.where(np.arange(2 * n) % 2 == 0, 0.2, 0.2 * inner)
    poly = shapely.Polygon(np.c_[r * np.cos(t), r * np.sin(t)])
    g = np.arange(-0.25, 0.25, b) + shift * b
    X, Y = np.meshgrid(g, g)
    mask = shapely.contains_xy(poly, X, Y)
    h = b / 2
    area = shapely.area(shapely.intersection(shapely.box(X - h, Y - h, X + h, Y + h), poly))
    area = np.where(area > 0, area, 0.0)
    orphan = (~mask) & (area > 0)
    pi, pj = np.nonzero(mask)
    for oi, oj in zip(*np.nonzero(orphan)):
        area[pi[np.argmin((pi - oi) ** 2 + (pj - oj) ** 2)], pj[np.argmin((pi - oi) ** 2 + (pj - oj) ** 2)]] += area[oi, oj]
    area[orphan] = 0.0
    want = np.where(mask, area, 0.0) * (poly.area / area[mask].sum())
    assert np.array_equal(_dual_areas(poly, X, Y, mask, b), want)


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
    """Edge particle: a structural neighbour missing or not linked to it, or one of its 8 grid links
    to another particle cut by the outline (a node beside a cut)."""
    pg, grid = _grid_of(pc, cell_cm)
    m = grid.mask
    ny, nx = m.shape
    edge = grid.edge()
    ok = _inside_links(pg, grid)

    def linked(i, j, a, c):
        for k, (di, dj) in enumerate(LINK_STEPS):
            if (a - i, c - j) == (di, dj):
                return ok[k, i, j]
            if (i - a, j - c) == (di, dj):
                return ok[k, a, c]
        raise AssertionError

    for i in range(ny):
        for j in range(nx):
            if not m[i, j]:
                assert not edge[i, j]
                continue
            nb = [(i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)]
            missing = any(not (0 <= a < ny and 0 <= c < nx and m[a, c] and linked(i, j, a, c)) for a, c in nb)
            diag = [(i + a, j + c) for a in (-1, 1) for c in (-1, 1)]
            cut = any(0 <= a < ny and 0 <= c < nx and m[a, c] and not linked(i, j, a, c) for a, c in diag)
            assert edge[i, j] == (missing or cut), (i, j)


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
    # a thin inverted V, 1 cm wide: the grid's only nodes, (0, 0.475) and (1, 0.475), are outside;
    # validation builds the grids, so check_pattern reports it, naming the piece
    pc = {"name": "crumb", "outline": [[0, 0], [0.1, 0], [0.5, 0.8], [0.9, 0], [1.0, 0], [0.5, 0.95]]}
    errs = errors_of(pattern([pc], cell_size=1.0))
    assert len(errs) == 1 and "piece 'crumb'" in errs[0] and "smaller than one cell" in errs[0]
    g = geom_of(pattern([pc], cell_size=0.1))
    with pytest.raises(ValueError, match="crumb"):
        discretize_piece(dataclasses.replace(g.pieces[0], cell=0.01))


# ------------------------------------------------------------------------------------------------
# links follow the fabric: none across a cut

def _inside_links(pg, grid) -> np.ndarray:
    """Independent: for every grid link between two particles, whether its segment lies in the
    piece (polygon widened by 1 nm, round), testing every link (no near-outline shortcut)."""
    poly = pg.polygon.buffer(1e-9)
    out = _pair_masks(grid)
    for k, (di, dj) in enumerate(LINK_STEPS):
        i, j = np.nonzero(out[k])
        segs = shapely.linestrings(np.stack([grid.uv[i, j], grid.uv[i + di, j + dj]], axis=1))
        out[k, i, j] = shapely.covers(poly, segs)
    return out


def _dart(width: float, cell: float, grain: float = 90.0) -> dict:
    pc = {"name": "d", "grain_deg": grain,
          "outline": [[0, 0], [10.37 - width / 2, 0], [10.37, 10], [10.37 + width / 2, 0], [20, 0], [20, 16], [0, 16]]}
    return pattern([pc], [seam("dart", side("d", 1, 2), side("d", 3, 2, "-"))], cell_size=cell)


@settings(max_examples=12)
@given(star_pieces(), CELLS)
def test_links_are_exactly_the_segments_inside_random_polygons(pc, cell_cm):
    pg, grid = _grid_of(pc, cell_cm)
    assert np.array_equal(grid.links, _inside_links(pg, grid))


@pytest.mark.parametrize("width,cell,grain", [(0.1, 1.0, 90.0), (0.3, 1.0, 90.0), (1.0, 0.3, 90.0),
                                              (0.2, 2.0, 90.0), (0.5, 1.0, 33.0), (3.0, 0.7, 90.0)])
def test_dart_cuts_the_links_across_it(width, cell, grain):
    """A V dart of mouth `width` cm: no link across it (the exact test, every link), so nodes either
    side of it are edge particles; links beyond its tip stay."""
    g = geom_of(_dart(width, cell, grain))
    pg = g.pieces[0]
    grid = discretize_piece(pg)
    assert np.array_equal(grid.links, _inside_links(pg, grid))
    across = _pair_masks(grid) & ~grid.links
    assert across.any()  # the grid would have linked across the dart
    cut = grid.cut()
    edge = grid.edge()
    for k, (di, dj) in enumerate(LINK_STEPS):
        i, j = np.nonzero(across[k])
        assert edge[i, j].all() and edge[i + di, j + dj].all() and cut[i, j].all()
    # every particle is linked to the rest: the wedge cuts the grid, never splits it
    assert _linked_count(grid) == int(grid.mask.sum())


def _pair_masks(grid) -> np.ndarray:
    out = np.zeros((4,) + grid.shape, dtype=bool)
    ny, nx = grid.shape
    for k, (di, dj) in enumerate(LINK_STEPS):
        for i in range(ny):
            for j in range(nx):
                a, c = i + di, j + dj
                out[k, i, j] = 0 <= a < ny and 0 <= c < nx and grid.mask[i, j] and grid.mask[a, c]
    return out


def _linked_count(grid) -> int:
    start = np.flatnonzero(grid.mask)[:1]
    return 1 + sum(len(layer) for layer in linked_layers(grid.links, start))


def test_corner_tip_node_linked_to_nothing_is_no_particle():
    """A node inside a narrow corner whose every grid link leaves the piece would have no fabric
    around it: it is dropped, its area goes to its neighbours, and the mass stays exact."""
    # a thin spike from the top of a 10 x 10 cm base out to (13, 14), slope 1/2: the nodes inside it,
    # (7, 11), (9, 12), (11, 13), (13, 14), are no grid neighbours of each other, and every link to
    # the base leaves the piece
    pc = {"name": "spike", "outline": [[0, 0], [10, 0], [10, 10], [5.3, 10], [13, 14], [4.9, 10], [0, 10]]}
    pg, grid = _grid_of(pc, 1.0)
    uv = grid.uv.reshape(-1, 2)
    inside = shapely.contains_xy(pg.polygon, uv[:, 0], uv[:, 1])
    lone = (inside | (shapely.distance(pg.polygon.exterior, shapely.points(uv)) < 1e-9)) & (uv[:, 1] > 0.105)
    assert lone.sum() == 4 and not grid.mask.reshape(-1)[lone].any()
    assert (grid.area * 0.2).sum() == pytest.approx(0.2 * pg.polygon.area, rel=1e-9)
    assert _linked_count(grid) == int(grid.mask.sum())


def test_areas_added_to_a_grid_are_those_of_a_full_discretisation():
    from pathlib import Path
    from engine.discretize import with_area
    from engine.pattern import load_pattern
    geom = load_pattern(Path(__file__).parent.parent / "patterns" / "dress.json")
    for pg in geom.pieces:
        full, bare = discretize_piece(pg), discretize_piece(pg, with_area=False)
        assert not bare.area.any()
        assert np.array_equal(with_area(bare, pg).area, full.area)


def test_dips_of_many_segments_are_those_of_each_one():
    from pathlib import Path
    from engine.pattern import load_pattern
    from engine.visibility import OutlineIndex
    rng = np.random.default_rng(7)
    seen = cuts = 0
    for name in ("tshirt", "trousers", "dress", "skirt"):
        geom = load_pattern(Path(__file__).parent.parent / "patterns" / f"{name}.json")
        for pg in geom.pieces:
            g = discretize_piece(pg, with_area=False)
            g._index = OutlineIndex(shapely.get_coordinates(g.outline)[:-1], shapely.is_ccw(g.outline), g.cell)
            o = pg.outline
            p = o.point_at(rng.uniform(0, o.length, 200))  # from the outline (as ties are) ...
            q = p + rng.normal(0, 3 * g.cell, p.shape)  # ... to points around it
            segs = shapely.linestrings(np.stack([p, q], axis=1))
            outside = shapely.difference(segs[~shapely.covers(g.inside, segs)], g.inside)
            outside = outside[[bool((shapely.get_num_coordinates(shapely.get_parts(x)) > 0).all()) for x in outside]]
            many = g._dips_only(outside)
            assert many.tolist() == [g._dips_only_one(x) for x in outside]
            seen += len(outside)
            cuts += int((~many).sum())
    assert seen > 100 and 0 < cuts < seen  # both answers met
