"""engine.weld: the welded garment mesh (closed seams share vertices) against the pieces mesh."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from engine import export as X
from engine import weld as W
from seamsim.cli import build_parser
from engine.model import build_model
from engine.pattern import load_pattern

TUBE = Path(__file__).resolve().parent.parent / "patterns" / "tube.json"


def _flat_pair(height_cm: float, slant: float = 0.0, b_width: float = 20.0) -> dict:
    """Two pieces side by side in one plane, sewn along their common edge (closed at rest).
    (slant 5.3 cm: no grid node lies on the slanted seam line, so only the bonding pairs weld.)"""
    a = {"name": "a", "outline": [[0, 0], [20, 0], [20 + slant, height_cm], [0, height_cm]]}
    b = {"name": "b", "outline": [[0, 0], [b_width, 0], [b_width, height_cm], [slant, height_cm]],
         "placement": {"translation": [20, 0, 0]}}
    return {"units": "cm", "cell_size": 1.0, "pieces": [a, b],
            "seams": [{"name": "side", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
                       "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}}]}


def _stats(faces: np.ndarray, n_vertices: int) -> dict:
    """Edge uses, consistent orientation, Euler characteristic, components, boundary loops."""
    F = np.asarray(faces)
    d = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    u, c = np.unique(np.sort(d, axis=1), axis=0, return_counts=True)
    _, per_dir = np.unique(d, axis=0, return_counts=True)
    graph = trimesh.graph.connected_components(u, nodes=np.unique(F))
    b = u[c == 1]
    loops = trimesh.graph.connected_components(b, nodes=np.unique(b)) if len(b) else []
    return {"max_uses": int(c.max()), "max_dir": int(per_dir.max()), "chi": len(np.unique(F)) - len(u) + len(F),
            "components": len(graph), "loops": len(loops), "unused": n_vertices - len(np.unique(F))}


@pytest.fixture(scope="module")
def tube():
    return build_model(load_pattern(TUBE))


def test_tube_welded_is_one_manifold_cylinder(tube):
    pieces = X.mesh_topology(tube)
    w = W.welded_topology(tube)  # every seam, whatever the gap
    n_pairs = len(tube.pts.pair_a)
    assert _stats(pieces.faces, pieces.n_vertices)["components"] == 2
    s = _stats(w.faces, w.n_vertices)
    # one surface, every edge shared by at most two faces, one orientation, a cylinder (chi 0)
    # whose only boundary is its two hems
    assert s == {"max_uses": 2, "max_dir": 1, "chi": 0, "components": 1, "loops": 2, "unused": 0}
    # the tube's bonding particles are grid particles: each pair is one vertex less
    assert w.n_vertices == pieces.n_vertices - n_pairs
    assert len(w.faces) == len(pieces.faces)
    # a welded vertex is the midpoint of its pair
    x, xe = tube.x0.reshape(-1, 3), tube.emb_x0
    P = w.positions(x, xe)
    va = w.embedded_vertex[tube.pts.pair_a]
    assert np.array_equal(va, w.embedded_vertex[tube.pts.pair_b])
    assert np.allclose(P[va], 0.5 * (xe[tube.pts.pair_a] + xe[tube.pts.pair_b]), atol=1e-12)


def test_export_modes_and_closed_seams(tube, tmp_path):
    x, xe = tube.x0.reshape(-1, 3), tube.emb_x0
    # at rest the tube's seams are centimetres open: nothing is welded, welded == pieces
    assert W.closed_seams(tube, xe) == ()
    assert len(X.garment_mesh(tube, x, xe).vertices) == X.mesh_topology(tube).n_vertices
    # sew it: put both sides of every pair at its midpoint (moving only the embedded points is enough)
    xs = xe.copy()
    mid = 0.5 * (xe[tube.pts.pair_a] + xe[tube.pts.pair_b])
    xs[tube.pts.pair_a], xs[tube.pts.pair_b] = mid, mid
    assert W.closed_seams(tube, xs) == (0, 1)
    welded = X.garment_mesh(tube, x, xs)
    pieces = X.garment_mesh(tube, x, xs, export="pieces")
    assert len(welded.vertices) == len(pieces.vertices) - len(tube.pts.pair_a)
    assert np.array_equal(pieces.faces, X.mesh_topology(tube).faces)  # today's separate pieces
    with pytest.raises(ValueError, match="export must be one of welded, pieces"):
        X.garment_mesh(tube, x, xs, export="stitched")
    # the GLB is one primitive with the welded vertices
    path = X.export_mesh(welded, tmp_path / "w.glb")
    loaded = trimesh.load(path, force="mesh", process=False)
    assert len(loaded.vertices) == len(welded.vertices) and len(loaded.faces) == len(welded.faces)


@pytest.mark.parametrize("height,slant,b_width", [(25.0, 0.0, 20.0), (25.5, 0.0, 20.5), (25.0, 5.3, 20.0)],
                         ids=["grid-seam", "grid-seam-R-not-b", "slanted"])
def test_flat_pair_welds_into_one_sheet(height, slant, b_width):
    m = build_model(load_pattern(_flat_pair(height, slant, b_width)))
    x, xe = m.x0.reshape(-1, 3), m.emb_x0
    assert W.closed_seams(m, xe) == (0,)
    mesh = X.garment_mesh(m, x, xe)
    topo = X.export_topology(m, xe)
    s = _stats(mesh.faces, len(mesh.vertices))
    assert s == {"max_uses": 2, "max_dir": 1, "chi": 1, "components": 1, "loops": 1, "unused": 0}
    # no hole, no overlap: the sheet's area is the two pieces', every face faces +z
    assert mesh.area == pytest.approx(sum(p.area for p in m.pieces), rel=1e-3)
    assert mesh.face_normals[:, 2].min() > 0.999
    assert not topo.warnings
    pieces = X.mesh_topology(m)
    if b_width != 20.0:
        # a's seam runs along a grid column with bonding spacing 25.5 / 26 cm: the boundary there
        # is the cells' edges, not the bonding particles (b's grid is offset: its boundary is
        # the bonding particles), so the weld splits each side's edges at the other's vertices
        assert len(mesh.faces) > len(pieces.faces)
    else:
        assert mesh.vertices.shape[0] == pieces.n_vertices - len(m.pts.pair_a)


def test_colours_average_across_the_seam():
    m = build_model(load_pattern(_flat_pair(25.0)))
    x, xe = m.x0.reshape(-1, 3), m.emb_x0
    topo = X.export_topology(m, xe)
    N = m.H * m.W
    cp = np.zeros((N, 3), np.uint8)
    cp[m.piece_id.reshape(-1) == 1] = 200  # piece b red, piece a black
    ce = np.zeros((len(m.pts.uv), 3), np.uint8)
    ce[m.pts.piece == 1] = 200
    c = topo.values(cp, ce)
    v = topo.embedded_vertex[m.pts.pair_a]
    assert (c[v] == 100).all()  # a welded vertex takes the mean of its two sides
    far = topo.particle_vertex[np.nonzero(m.piece_id.reshape(-1) == 1)[0][-1]]
    assert (c[far] == 200).all()


def test_cli_export_option():
    from engine.options import options_from_args
    args = build_parser().parse_args(["assemble", "tube", "--export", "pieces"])
    assert options_from_args(args).export == "pieces"
    assert options_from_args(build_parser().parse_args(["assemble", "tube"])).export == "welded"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["assemble", "tube", "--export", "glued"])


@pytest.mark.parametrize("spec", ["gc_skirt_2panel_gathered_wb.json", "gc_shirt_mean.json"])
def test_garmentcode_garments_weld_into_one_manifold_mesh(spec):
    # GarmentCode's own panels (gathers, a waistband, sleeves, cuffs, collar): every seam zipped
    path = Path(__file__).resolve().parent / "data" / "garmentcode" / spec
    m = build_model(load_pattern(path))
    w = W.welded_topology(m)
    s = _stats(w.faces, w.n_vertices)
    assert s["components"] == 1 and s["max_uses"] == 2 and s["unused"] == 0
    assert not w.warnings
    assert len(w.welded_seams) == len(m.seam_names)
