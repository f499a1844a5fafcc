"""engine.model: the packed atlas Model -- mass, layout, link counts and stiffness maps, embedded
points, darts."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import geom_of, pattern, rect, seam, side, star_pieces, two_rects
from engine.material import lattice_for
from engine.model import build_model


def _rect_model(nx: int, ny: int, cell_cm: float = 1.0, grain: float = 90.0, fabric: str = "cotton"):
    """One rectangle with exactly nx x ny grid nodes (weft x warp)."""
    w, h = (nx - 1) * cell_cm, (ny - 1) * cell_cm
    if grain == 0.0:
        w, h = h, w
    g = geom_of(pattern([rect("r", w, h, grain_deg=grain, fabric=fabric)], cell_size=cell_cm))
    return g, build_model(g)


@pytest.mark.parametrize("nx,ny,grain", [(41, 61, 90.0), (5, 3, 90.0), (3, 2, 90.0), (17, 30, 0.0), (2, 2, 90.0)])
def test_rectangle_link_counts_are_a_full_lattice(nx, ny, grain):
    g, m = _rect_model(nx, ny, grain=grain)
    assert m.pieces[0].shape == (ny, nx)
    assert m.n_particles == nx * ny
    lc = m.link_count()
    assert lc["structural"] == (nx - 1) * ny + nx * (ny - 1)
    assert lc["shear"] == 2 * (nx - 1) * (ny - 1)
    assert lc["bending"] == max(nx - 2, 0) * ny + nx * max(ny - 2, 0)
    assert lc["seam_pairs"] == 0 and lc["ties"] == 0
    assert lc["total"] == lc["structural"] + lc["shear"] + lc["bending"]


def test_rectangle_stiffness_maps():
    nx, ny = 9, 7
    g, m = _rect_model(nx, ny, cell_cm=2.0, fabric="11oz-black-denim")
    lat = lattice_for(g.pieces[0].fabric, 0.02)
    sl = (slice(0, ny), slice(0, nx))
    kx, ky, kd1, kd2 = m.kx[sl], m.ky[sl], m.kd1[sl], m.kd2[sl]
    # structural: full stiffness inside, half on the boundary (one adjacent cell), none past the end
    assert np.allclose(kx[1:-1, :-1], lat.kx) and np.allclose(kx[[0, -1], :-1], lat.kx / 2)
    assert (kx[:, -1] == 0).all()
    assert np.allclose(ky[:-1, 1:-1], lat.ky) and np.allclose(ky[:-1, [0, -1]], lat.ky / 2)
    assert (ky[-1, :] == 0).all()
    # one diagonal pair per cell
    assert np.allclose(kd1[:-1, :-1], lat.kd) and (kd1[-1, :] == 0).all() and (kd1[:, -1] == 0).all()
    assert np.allclose(kd2[:-1, 1:], lat.kd) and (kd2[-1, :] == 0).all() and (kd2[:, 0] == 0).all()
    # bending centred on nodes with both neighbours
    assert np.allclose(m.kbx[sl][:, 1:-1], lat.kb_weft) and (m.kbx[sl][:, [0, -1]] == 0).all()
    assert np.allclose(m.kby[sl][1:-1, :], lat.kb_warp) and (m.kby[sl][[0, -1], :] == 0).all()
    assert np.allclose(m.rest[sl], 0.02)
    f = g.pieces[0].fabric
    assert np.allclose(m.stiffening[sl], [f.stiffening_weft, f.stiffening_warp])
    assert np.allclose(m.friction[sl], f.friction)


def test_half_stiffness_on_a_slanted_boundary():
    """A link with only one complete cell beside it is a boundary link: half stiffness."""
    A = {"name": "A", "outline": [[0, 0], [40, 0], [30, 60], [0, 60]]}
    g = geom_of(pattern([A]))
    m = build_model(g)
    lat = m.pieces[0].lattice
    ny, nx = m.pieces[0].shape
    mask = m.pieces[0].grid.mask
    cell = mask[:-1, :-1] & mask[:-1, 1:] & mask[1:, :-1] & mask[1:, 1:]
    cp = np.pad(cell, 1)
    for i in range(ny):
        for j in range(nx - 1):
            if not (mask[i, j] and mask[i, j + 1]):
                assert m.kx[i, j] == 0
                continue
            n_cells = int(cp[i, j + 1]) + int(cp[i + 1, j + 1])  # cells (i-1, j) and (i, j)
            assert m.kx[i, j] == pytest.approx(lat.kx * max(n_cells, 1) / 2)


@settings(max_examples=8)
@given(star_pieces("p1"), star_pieces("p2"), st.sampled_from(["cotton", "11oz-black-denim", "gray-interlock"]),
       st.sampled_from([1.0, 1.5, 2.0]))
def test_mass_and_atlas_layout(p1, p2, fabric, cell2):
    p2["fabric"], p2["cell_size"] = fabric, cell2
    g = geom_of(pattern([p1, p2], cell_size=1.0))
    m = build_model(g)
    want = sum(pg.fabric.areal_density * pg.polygon.area for pg in g.pieces)
    assert m.mass.sum() == pytest.approx(want, rel=1e-9)
    for pg, info in zip(g.pieces, m.pieces):
        assert info.mass == pytest.approx(pg.fabric.areal_density * pg.polygon.area, rel=1e-9)
        assert info.area == pytest.approx(pg.polygon.area)
    # layout: each piece's particles in its own columns, one dead column between pieces
    assert m.W == sum(i.shape[1] + 1 for i in m.pieces)
    assert m.H == max(i.shape[0] for i in m.pieces)
    cols = np.arange(m.W)
    for k, info in enumerate(m.pieces):
        ny, nx = info.shape
        own = (cols >= info.col0) & (cols < info.col0 + nx)
        block = m.piece_id[:, own]
        assert (block[:ny][info.grid.mask] == k).all()
        assert (block[:ny][~info.grid.mask] == -1).all() and (block[ny:] == -1).all()
        assert not (m.piece_id[:, ~own] == k).any()
        assert (m.piece_id[:, info.col0 + nx] == -1).all()  # the dead column
        assert np.allclose(m.uv[:ny, own][info.grid.mask], info.grid.uv[info.grid.mask])
        assert np.allclose(m.rest[:ny, own][info.grid.mask], info.grid.cell)
    alive = m.piece_id >= 0
    assert ((m.mass > 0) == alive).all() and ((m.inv_mass > 0) == alive).all()
    assert np.allclose(m.inv_mass[alive] * m.mass[alive], 1.0)
    assert m.n_particles == sum(int(i.grid.mask.sum()) for i in m.pieces)
    for arr in (m.kx, m.ky, m.kd1, m.kd2, m.kbx, m.kby, m.rest, m.friction):
        assert (arr[~alive] == 0).all()
    assert (m.x0[~alive] == 0).all()
    # links never cross into a dead node or another piece
    pid = m.piece_id
    assert (pid[:, :-1][m.kx[:, :-1] > 0] == pid[:, 1:][m.kx[:, :-1] > 0]).all()
    assert (pid[:-1][m.ky[:-1] > 0] == pid[1:][m.ky[:-1] > 0]).all()
    assert (m.kx[:, -1] == 0).all() and (m.ky[-1] == 0).all()


def test_placement_and_embedded_rest_positions():
    d = two_rects()
    d["pieces"][0]["placement"] = {"translation": [-20, 80, 15], "rotation_deg": [0, 30, 0]}
    d["pieces"][1]["placement"] = {"translation": [-20, 80, -15], "rotation_deg": [0, 180, 0],
                                   "wrap": {"radius": 18, "at": 20}}
    g = geom_of(d)
    m = build_model(g)
    for pg, info in zip(g.pieces, m.pieces):
        ny, nx = info.shape
        x = m.x0[:ny, info.col0:info.col0 + nx][info.grid.mask]
        assert np.allclose(x, pg.to_world(info.grid.uv[info.grid.mask]))
        sel = m.pts.piece == pg.index
        assert np.allclose(m.emb_x0[sel], pg.to_world(m.pts.uv[sel]))
    assert np.allclose(m.x0[0, 0], [-0.2, 0.8, 0.15])


def test_loops_walk_each_outline_in_arclength_order():
    g = geom_of(two_rects())
    m = build_model(g)
    for pg, info in zip(g.pieces, m.pieces):
        sel = np.nonzero(m.pts.piece == pg.index)[0]
        assert sorted(info.loop.tolist()) == sel.tolist()
        assert (np.diff(m.pts.s[info.loop]) >= 0).all()


def test_dart_builds():
    """A seam within one piece: a V notch closed by a dart."""
    pc = {"name": "bodice", "outline": [[0, 0], [20, 0], [25, 15], [30, 0], [50, 0], [50, 40], [0, 40]]}
    d = pattern([pc], [seam("dart", side("bodice", 1, 2), side("bodice", 3, 2, "-"))])
    g = geom_of(d)
    for join in ("bonding", "naive"):
        m = build_model(g, join)
        assert m.seam_pieces == [(0, 0)] and m.seam_names == ["dart"]
        n = int(m.pts.seam_n[0])
        assert n == 17  # sqrt(5^2 + 15^2) = 15.8 cm, 1 cm cells: 16 intervals
        assert len(m.pts.pair_a) == n and (m.pts.piece[m.pts.pair_a] == 0).all()
        assert (m.pts.piece[m.pts.pair_b] == 0).all()
        assert np.allclose(m.pts.uv[m.pts.pair_a[0]], [0.2, 0]) and np.allclose(m.pts.uv[m.pts.pair_b[0]], [0.3, 0])
        assert np.allclose(m.pts.uv[m.pts.pair_a[-1]], [0.25, 0.15]) and np.allclose(m.pts.uv[m.pts.pair_b[-1]], [0.25, 0.15])
        assert (m.emb.n_ties[m.pts.seam >= 0] >= 1).all()
        assert m.mass.sum() == pytest.approx(g.pieces[0].polygon.area * g.pieces[0].fabric.areal_density, rel=1e-9)
        assert "dart" in m.summary()


def test_summary_and_bad_join():
    g = geom_of(two_rects())
    m = build_model(g)
    s = m.summary()
    assert "front" in s and "back" in s and "N_s = 61" in s and "bonding join" in s
    lc = m.link_count()
    assert lc["seam_pairs"] == 61
    assert lc["ties"] == int(m.emb.n_ties[m.pts.seam >= 0].sum())
    with pytest.raises(ValueError, match="join"):
        build_model(g, join="glue")


def test_grid_runs_cover_exactly_the_live_nodes_and_every_link_owner():
    """The grid passes (grid_forces_soa, grid_normals, leapfrog) visit only Model.spans: for a built
    model those are the live nodes, the particles (every link starts at one); a stiffness or an
    inverse mass put on a dead node widens the runs to it."""
    m = build_model(geom_of(two_rects(20, 30)))
    ptr, runs = m.spans
    walked = np.zeros((m.H, m.W), bool)
    for i in range(m.H):
        for j0, j1 in runs[ptr[i]:ptr[i + 1]]:
            walked[i, j0:j1] = True
    assert np.array_equal(walked, m.rest > 0) and np.array_equal(walked, m.inv_mass > 0)
    dead = np.argwhere(m.rest == 0)
    assert len(dead)  # the atlas has dead nodes (between and around the pieces)
    i, j = dead[0]
    kbx = m.kbx.copy()
    kbx[i, j] = 1e-6
    ptr, runs = m.replaced(kbx=kbx).spans
    assert any(j0 <= j < j1 for j0, j1 in runs[ptr[i]:ptr[i + 1]])
    assert not any(j0 <= j < j1 for j0, j1 in m.spans[1][m.spans[0][i]:m.spans[0][i + 1]])
    inv_mass = m.inv_mass.copy()
    inv_mass[i, j] = 1.0
    ptr, runs = m.replaced(inv_mass=inv_mass).spans
    assert any(j0 <= j < j1 for j0, j1 in runs[ptr[i]:ptr[i + 1]])


# ------------------------------------------------------------------------------------------------
# cuts: no link, shear or bending stencil across the outline

def _link_segments(m) -> tuple[np.ndarray, np.ndarray]:
    """(start, end) uv of every live link and bending stencil of the model, and its piece: kx, ky,
    kd1, kd2 > 0, and the whole 2 b span (j - 1 -> j + 1, i - 1 -> i + 1) of every kbx, kby > 0."""
    uv = m.uv
    segs, piece = [], []
    for k, (di, dj), back in ((m.kx, (0, 1), 0), (m.ky, (1, 0), 0), (m.kd1, (1, 1), 0), (m.kd2, (1, -1), 0),
                              (m.kbx, (0, 1), 1), (m.kby, (1, 0), 1)):
        i, j = np.nonzero(k > 0)
        segs.append(np.stack([uv[i - back * di, j - back * dj], uv[i + di, j + dj]], axis=1))
        piece.append(m.piece_id[i, j])
    return np.concatenate(segs), np.concatenate(piece)


@pytest.mark.parametrize("width,cell", [(0.09, 0.3), (1.0, 0.3), (0.3, 1.0), (1.0, 1.0), (3.0, 1.0), (0.6, 2.0),
                                        (6.0, 2.0)])
def test_no_link_crosses_the_outline(width, cell):
    """A panel with a V dart of mouth `width` cm (0.3 b .. 3 b) at cells 0.3 .. 2 cm: every live link
    segment, shear diagonal and bending stencil lies in the piece; the dart cut some; every particle
    keeps at least one link; the mass is still exact."""
    pc = {"name": "p", "outline": [[0, 0], [10.37 - width / 2, 0], [10.37, 10], [10.37 + width / 2, 0],
                                   [20, 0], [20, 16], [0, 16]]}
    g = geom_of(pattern([pc], [seam("dart", side("p", 1, 2), side("p", 3, 2, "-"))], cell_size=cell))
    m = build_model(g)
    segs, _ = _link_segments(m)
    inside = shapely.covers(g.pieces[0].polygon.buffer(1e-9), shapely.linestrings(segs))
    assert inside.all(), segs[~inside][:3]
    full = build_model(geom_of(pattern([rect("p", 20, 16)], cell_size=cell)))
    assert m.link_count()["structural"] < full.link_count()["structural"]
    assert m.mass.sum() == pytest.approx(g.pieces[0].polygon.area * g.pieces[0].fabric.areal_density, rel=1e-9)
    live = m.mass > 0
    linked = (m.kx > 0) | (m.ky > 0) | (m.kd1 > 0) | (m.kd2 > 0)
    linked[:, 1:] |= m.kx[:, :-1] > 0
    linked[1:, :] |= m.ky[:-1, :] > 0
    linked[1:, 1:] |= m.kd1[:-1, :-1] > 0
    linked[1:, :-1] |= m.kd2[:-1, 1:] > 0
    assert linked[live].all()


def test_bundled_garments_have_no_link_across_the_outline():
    """The bundled patterns (the skirt has darts; armholes and necklines are concave): no live link
    or bending stencil leaves its piece."""
    from pathlib import Path

    from engine.pattern import load_pattern
    for path in sorted((Path(__file__).resolve().parent.parent / "patterns").glob("*.json")):
        g = load_pattern(path)
        m = build_model(g)
        segs, piece = _link_segments(m)
        for p, pg in enumerate(g.pieces):
            ok = shapely.covers(pg.polygon.buffer(1e-9), shapely.linestrings(segs[piece == p]))
            assert (piece == p).any() and ok.all(), (path.stem, pg.name)


def test_model_is_read_only_and_state_holds_the_run():
    """Nothing writes into a Model: its arrays (and its embedding's) are read-only; a run's values
    live in the State it gives, with the seed's jitter, and a snapshot restores in place."""
    m = build_model(geom_of(two_rects(20, 30)))
    for a in (m.x0, m.inv_mass, m.kx, m.emb.w, m.pts.pair_a, m.spans[1], m.outline_pairs[0]):
        with pytest.raises(ValueError, match="read-only"):
            a[...] = 0
    s0, s1 = m.state(), m.state(seed=7)
    N = m.H * m.W
    live = (m.mass > 0).reshape(N)
    assert s0.x.shape == (N, 3) and s0.x.flags.writeable and np.array_equal(s0.x, m.x0.reshape(N, 3))
    d = s1.x - s0.x
    assert (d[~live] == 0).all() and (d[live] != 0).all() and np.abs(d).max() < 1e-4
    assert np.array_equal(m.state(seed=7).x, s1.x)  # seeded: reproducible
    assert s0.stage == "sew" and s0.welded.shape == (len(m.pts.pair_a),) and s0.lam_pair.shape == (len(m.pts.pair_a), 3)
    assert len(s0.lam_chain) == len(m.seam_chains.a) > 0
    snap = s1.copy()
    x_arr = s1.x
    s1.x += 1.0
    s1.welded[:] = 1
    s1.t, s1.stage, s1.steps = 0.5, "drape", 64
    s1.restore(snap)
    assert s1.x is x_arr and np.array_equal(s1.x, snap.x) and not s1.welded.any()
    assert (s1.t, s1.stage, s1.steps) == (0.0, "sew", 0)


def _arrays(m) -> dict:
    """Every array of a Model, its embedding, points and pieces' grids, by name."""
    import dataclasses
    out = {}
    for name, obj in (("model", m), ("emb", m.emb), ("pts", m.pts)):
        out.update({f"{name}.{f.name}": getattr(obj, f.name) for f in dataclasses.fields(obj)
                    if isinstance(getattr(obj, f.name), np.ndarray)})
    for k, p in enumerate(m.pieces):
        out.update({f"piece{k}.{f}": getattr(p.grid, f) for f in ("mask", "area", "uv", "links", "origin")})
        out[f"piece{k}.loop"] = p.loop
    return out


@pytest.mark.parametrize("name", ["tshirt", "skirt", "trousers"])
def test_a_build_from_validations_grids_and_ties_is_bit_identical(name):
    import dataclasses
    from pathlib import Path
    from engine.pattern import load_pattern
    geom = load_pattern(Path(__file__).parent.parent / "patterns" / f"{name}.json")
    assert geom.built is not None and geom.built.fits(geom)
    moved = dataclasses.replace(geom, pieces=[dataclasses.replace(pg, translation=pg.translation + 0.1)
                                              for pg in geom.pieces])
    assert moved.built.fits(moved)  # a placement moved (engine.ringfit) keeps the grids and ties
    fresh = dataclasses.replace(moved, built=None)
    a, b = _arrays(build_model(moved)), _arrays(build_model(fresh))
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k


def test_validations_grids_are_not_reused_for_other_pieces_or_joins():
    import dataclasses
    from pathlib import Path
    from engine.pattern import load_pattern
    geom = load_pattern(Path(__file__).parent.parent / "patterns" / "tube.json")
    coarser = dataclasses.replace(geom, pieces=[dataclasses.replace(pg, cell=pg.cell * 2) for pg in geom.pieces])
    assert not geom.built.fits(coarser)
    assert not geom.built.fits(dataclasses.replace(geom, seams=geom.seams[:-1]))
    naive = build_model(geom, join="naive")
    assert np.array_equal(naive.emb.idx, build_model(dataclasses.replace(geom, built=None), join="naive").emb.idx)
