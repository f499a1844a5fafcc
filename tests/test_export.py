"""engine.export: the garment mesh (cells + band to the exact outline), its static topology, and
GLB / OBJ / PLY files (GLB colours linear, the others sRGB)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import trimesh

from engine import export as X
from engine import topology as TP
from engine import tension as T
from engine.crossings import self_crossings
from engine.model import build_model
from engine.pattern import load_pattern

SLANTED = {"name": "slanted", "outline": [[0, 0], [20, 0], [25, 30], [0, 30]],
           "curves": [{"edge": 2, "kind": "quadratic", "control": [[12, 36]]}]}
RECT = {"name": "rect", "outline": [[0, 0], [20, 0], [20, 25], [0, 25]]}


def _pat(*pieces, seams=(), cell=1.0):
    return {"units": "cm", "cell_size": cell, "pieces": list(pieces), "seams": list(seams)}


def _clockwise(piece):
    return {**piece, "name": piece["name"] + "_cw", "outline": piece["outline"][::-1], "curves": []}


def _pair(join="bonding"):
    """The slanted piece and its mirror (given clockwise), sewn along the slanted edge."""
    a = {"name": "a", "outline": [[0, 0], [20, 0], [25, 30], [0, 30]], "placement": {"translation": [-40, 0, 0]}}
    b = {"name": "b", "outline": [[0, 0], [0, 30], [-5, 30], [-20, 0]][::-1], "placement": {"translation": [40, 0, 0]}}
    # b: vertices 0 (-20,0), 1 (-5,30), 2 (0,30), 3 (0,0); slanted edge 0 -> 1
    return build_model(load_pattern(_pat(a, b, seams=[{"name": "s", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
                                                       "b": {"piece": "b", "from": 0, "to": 1, "dir": "+"}}])), join)


def _sheet_stats(mesh):
    """(max faces per edge, max uses of a directed edge, Euler characteristic over used vertices)."""
    F = np.asarray(mesh.faces)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    _, per_edge = np.unique(np.sort(e, axis=1), axis=0, return_counts=True)
    _, per_dir = np.unique(e, axis=0, return_counts=True)
    V = len(np.unique(F))
    return int(per_edge.max()), int(per_dir.max()), V - len(per_edge) + len(F)


def _boundary_vertices(mesh):
    F = np.asarray(mesh.faces)
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    u, c = np.unique(e, axis=0, return_counts=True)
    return np.unique(u[c == 1])


@pytest.fixture(scope="module")
def slanted():
    return build_model(load_pattern(_pat(SLANTED)))


def _rest_mesh(model, colors=None):
    return X.garment_mesh(model, model.x0.reshape(-1, 3), model.emb_x0, colors)


@pytest.mark.parametrize("piece", [RECT, SLANTED, _clockwise(SLANTED)], ids=["rect", "slanted", "clockwise"])
def test_mesh_is_a_disk_with_the_polygon_area(piece):
    m = build_model(load_pattern(_pat(piece)))
    mesh = _rest_mesh(m)
    per_edge, per_dir, chi = _sheet_stats(mesh)
    assert per_edge <= 2  # a sheet: no edge shared by three faces
    assert per_dir == 1  # consistent orientation
    assert chi == 1  # one disk
    area = m.pieces[0].area
    assert mesh.area == pytest.approx(area, rel=1e-3)
    # normals: +z of the piece plane (the piece's outside), also for a clockwise outline
    assert mesh.face_normals[:, 2].min() > 0.999
    topo = X.mesh_topology(m)
    assert not topo.warnings
    # the boundary is the exact outline, not the staircase
    poly = shapely.Polygon(np.asarray(load_pattern(_pat(piece)).pieces[0].outline.points))
    bv = mesh.vertices[_boundary_vertices(mesh)]
    d = shapely.distance(poly.exterior, shapely.points(bv[:, :2]))
    assert d.max() < 1e-7


def test_band_closes_the_staircase(slanted):
    topo = X.mesh_topology(slanted)
    assert topo.n_band_faces > 0
    mesh = _rest_mesh(slanted)
    cells = trimesh.Trimesh(mesh.vertices, topo.faces[:topo.n_cell_faces], process=False)
    # the complete cells alone miss a visible part of the piece; with the band it is within 0.1 %
    assert cells.area < 0.97 * slanted.pieces[0].area
    assert mesh.area == pytest.approx(slanted.pieces[0].area, rel=1e-3)


def test_topology_is_static_and_positions_update(slanted):
    t1 = X.mesh_topology(slanted)
    assert X.mesh_topology(slanted) is t1  # cached
    x = slanted.x0.reshape(-1, 3) * 1.1
    xe = T.embedded_values(slanted, x)
    mesh = X.garment_mesh(slanted, x, xe)
    assert np.array_equal(mesh.faces, t1.faces)
    assert np.allclose(mesh.vertices, t1.positions(x, xe))
    assert mesh.area == pytest.approx(1.21 * slanted.pieces[0].area, rel=1e-3)
    # every vertex is a live particle or an embedded point, each used by a face
    assert set(np.unique(t1.faces)) == set(range(t1.n_vertices))
    n = t1.n_particle_vertices
    assert (t1.vertex_particle[:n] >= 0).all() and (t1.vertex_embedded[n:] >= 0).all()
    assert (slanted.mass.reshape(-1)[t1.vertex_particle[:n]] > 0).all()


@pytest.mark.parametrize("join", ["bonding", "naive"])
def test_two_pieces_and_joins(join):
    m = _pair(join)
    mesh = _rest_mesh(m, "tension")
    per_edge, per_dir, chi = _sheet_stats(mesh)
    assert per_edge <= 2 and per_dir == 1 and chi == 2
    assert mesh.face_normals[:, 2].min() > 0.999
    total = sum(p.area for p in m.pieces)
    if join == "bonding":
        assert mesh.area == pytest.approx(total, rel=1e-3)
    else:  # the naive seam follows the staircase: the mesh loses the band along it
        assert mesh.area < (1 - 2e-3) * total
    assert mesh.visual.vertex_colors.shape == (len(mesh.vertices), 4)


def test_colour_inputs(slanted):
    topo = X.mesh_topology(slanted)
    x = slanted.x0.reshape(-1, 3)
    per_particle = np.zeros((slanted.H * slanted.W, 3), np.uint8)
    per_particle[:, 0] = 200
    mesh = X.garment_mesh(slanted, x, slanted.emb_x0, per_particle)
    assert (mesh.visual.vertex_colors[:, 0] == 200).all()
    per_vertex = np.full((topo.n_vertices, 3), 7, np.uint8)
    mesh = X.garment_mesh(slanted, x, slanted.emb_x0, per_vertex)
    assert (mesh.visual.vertex_colors[:, :3] == 7).all()
    with pytest.raises(ValueError):
        X.garment_mesh(slanted, x, slanted.emb_x0, np.zeros((5, 3), np.uint8))
    with pytest.raises(ValueError):
        X.garment_mesh(slanted, x, slanted.emb_x0, "rainbow")


def _coloured_mesh(model):
    topo = X.mesh_topology(model)
    rng = np.random.default_rng(0)
    c = rng.integers(0, 256, size=(topo.n_vertices, 3)).astype(np.uint8)
    return _rest_mesh(model, c), c


def test_glb_colours_are_linear(slanted, tmp_path):
    mesh, c = _coloured_mesh(slanted)
    path = X.export_mesh(mesh, tmp_path / "g.glb")
    doc, binary = X.read_glb_json(path.read_bytes())
    prim = doc["meshes"][0]["primitives"][0]
    col = X.glb_accessor(doc, binary, prim["attributes"]["COLOR_0"])
    acc = doc["accessors"][prim["attributes"]["COLOR_0"]]
    assert acc["componentType"] == 5121 and acc["normalized"] is True
    expect = np.rint(T.srgb_to_linear(c) * 255).astype(np.uint8)
    assert np.array_equal(col[:, :3], expect)
    assert not np.array_equal(col[:, :3], c)  # really converted
    pos = X.glb_accessor(doc, binary, prim["attributes"]["POSITION"])
    assert np.allclose(pos, mesh.vertices, atol=1e-6)
    assert doc["materials"][prim["material"]]["doubleSided"] is True
    # the mesh object itself keeps sRGB
    assert np.array_equal(mesh.visual.vertex_colors[:, :3], c)
    loaded = trimesh.load(path, force="mesh", process=False)
    assert len(loaded.faces) == len(mesh.faces)
    assert loaded.area == pytest.approx(mesh.area, rel=1e-5)


@pytest.mark.parametrize("suffix", [".obj", ".ply"])
def test_obj_ply_round_trip(slanted, tmp_path, suffix):
    mesh, c = _coloured_mesh(slanted)
    path = X.export_mesh(mesh, tmp_path / f"g{suffix}")
    loaded = trimesh.load(path, force="mesh", process=False)
    assert len(loaded.vertices) == len(mesh.vertices)
    assert np.array_equal(np.asarray(loaded.faces), np.asarray(mesh.faces))
    assert np.allclose(loaded.vertices, mesh.vertices, atol=1e-6)
    assert loaded.area == pytest.approx(mesh.area, rel=1e-6)
    got = np.asarray(loaded.visual.vertex_colors)[:, :3].astype(int)
    assert np.abs(got - c.astype(int)).max() <= 1  # sRGB as given (OBJ stores floats)


def test_unknown_format_is_a_clear_error(slanted, tmp_path):
    mesh = _rest_mesh(slanted)
    with pytest.raises(ValueError, match="unsupported format '.stl'"):
        X.export_mesh(mesh, tmp_path / "g.stl")
    with pytest.raises(ValueError, match="no suffix"):
        X.export_mesh(mesh, tmp_path / "g")


def _star_piece(seed: int) -> dict:
    """A random star-shaped piece with a random grain, one curved edge half the time."""
    rng = np.random.default_rng(seed)
    k = int(rng.integers(3, 9))
    radii, gaps = rng.uniform(6, 20, k), rng.uniform(0.5, 1.5, k)
    ang = rng.uniform(0, 6) + 2 * np.pi * np.concatenate([[0.0], np.cumsum(gaps[:-1])]) / gaps.sum()
    outline = [[float(r * np.cos(a)), float(r * np.sin(a))] for r, a in zip(radii, ang)]
    if rng.integers(2):
        outline = outline[::-1]
    piece = {"name": f"star{seed}", "outline": outline, "grain_deg": float(rng.uniform(0, 180))}
    if rng.random() < 0.5:
        e = int(rng.integers(k))
        mid = (np.array(outline[e]) + np.array(outline[(e + 1) % k])) / 2 + rng.uniform(-3, 3, 2)
        piece["curves"] = [{"edge": e, "kind": "quadratic", "control": [mid.tolist()]}]
    return piece


@pytest.mark.parametrize("seed,cell", [(1, 0.5), (2, 1.0), (3, 1.7), (4, 0.5), (5, 1.0)])
def test_random_pieces_mesh_as_disks(seed, cell):
    m = build_model(load_pattern(_pat(_star_piece(seed), cell=cell)))
    mesh = _rest_mesh(m)
    per_edge, per_dir, chi = _sheet_stats(mesh)
    assert (per_edge, per_dir, chi) == (2, 1, 1)
    assert mesh.area == pytest.approx(m.pieces[0].area, rel=5e-3)
    assert mesh.face_normals[:, 2].min() > 0.999
    assert not X.mesh_topology(m).warnings


def _folded_pair():
    """Two pieces sewn along a 25.3 cm edge; a's grid nodes lie 0.05 cells inside its outline
    (a's last column is a sliver of band away from the seam), b's 0.3 cells inside."""
    a = {"name": "a", "outline": [[0, 0], [20.1, 0], [20.1, 25.3], [0, 25.3]]}
    b = {"name": "b", "outline": [[0, 0], [20.6, 0], [20.6, 25.3], [0, 25.3]], "placement": {"translation": [30, 0, 0]}}
    seam = {"name": "s", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
            "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}}
    return build_model(load_pattern(_pat(a, b, seams=[seam])))


def _fold(m, dx, dz):
    """b folded up 90 degrees about the seam line (x = 20.1 cm); a's last column moved dx past the
    seam line and dz up: where an embedding of the seam's points at a sharp fold puts it."""
    uv, pid, live = m.uv.reshape(-1, 2), m.piece_id.reshape(-1), m.mass.reshape(-1) > 0
    a, b = (pid == 0) & live, (pid == 1) & live
    x = np.zeros((m.H * m.W, 3))
    x[a, :2] = uv[a]
    x[b, 0], x[b, 1], x[b, 2] = 0.201, uv[b, 1], uv[b, 0] - uv[b, 0].min() + 0.003
    last = a & (uv[:, 0] > 0.2)
    x[last, 0], x[last, 2] = 0.201 + dx, dz
    return x, T.embedded_values(m, x)


@pytest.mark.parametrize("rel", [0.0, TP.SLIVER_REL])
def test_band_slivers_are_not_drawn(monkeypatch, rel):
    """A grid node closer to the outline than SLIVER_REL cells (but not on it) is no mesh vertex:
    a band narrower than that inverts as soon as the seam's embedded points move past the node, and
    the welded mesh then crosses itself at a seam no particle passed through."""
    monkeypatch.setattr(TP, "SLIVER_REL", rel)
    m = _folded_pair()
    topo = X.mesh_topology(m)
    uv = m.uv.reshape(-1, 2)
    used = topo.vertex_particle[topo.vertex_particle >= 0]
    sliver = (m.piece_id.reshape(-1) == 0) & (m.mass.reshape(-1) > 0) & (uv[:, 0] > 0.2)  # a's last column
    assert sliver.sum() == 26
    mesh = _rest_mesh(m)
    assert mesh.area == pytest.approx(sum(p.area for p in m.pieces), rel=1e-3)  # the band covers it
    x, xe = _fold(m, 0.0006, 0.0005)
    welded = X.export_topology(m, xe, "welded")
    assert welded.welded_seams == (0,)
    n = self_crossings(welded.positions(x, xe), welded.faces)
    if rel > 0:
        assert not np.isin(np.nonzero(sliver)[0], used).any()
        assert n == 0
    else:  # the old mesh: the sliver column is drawn and its edges pass through b's band
        assert np.isin(np.nonzero(sliver)[0], used).all()
        assert n > 50
