"""The garment's static mesh topology per model: grid cells plus the band up to the exact outline.

Topology (static per model, `mesh_topology`, built once and kept on the Model as `model.topology`):
- Vertices are the live grid particles and the embedded points (bonding particles + hem points).
  An embedded point whose rest position coincides (within SNAP_TOL_M in the piece plane) with a
  grid particle of its piece or with another embedded point is drawn by that one vertex (the naive
  join's bonding particles ARE grid particles; seams meeting at a corner put two points there).
  Points no face uses are left out, so the mesh has no loose vertices.
- Faces, per piece, in the piece plane (uv):
  * every complete grid cell that lies inside the outline polygon, split along its up-right
    diagonal into two triangles;
  * the band between the cells and the outline: the region polygon(outline loop) minus the union
    of those cells. The outline loop is the piece's embedded points in arc-length order
    (PieceInfo.loop) at their rest positions in the plane (on the exact outline for the bonding
    join; the naive join's seam points sit on grid particles, so its mesh follows the staircase the
    naive join sews). The band's rings are given every grid particle and embedded point lying on
    them (so no T-junction with the cells), triangulated with shapely.constrained_delaunay_triangles
    and its triangle corners snapped back to point indices (SNAP_TOL_M); only non-degenerate
    triangles inside the band are kept. All of this runs in the piece's grid-index space (the
    piece plane rotated to the grain, shifted and scaled by 1 / b), where grid particles have exact
    integer coordinates, so the union of the cells is exact.
  * A grid particle closer than SLIVER_REL b to the outline (half a cell: its dual square reaches
    over it), but not on it, is no vertex of the mesh: its cells are left
    to the band, which then runs from the next row of particles to the outline. The band would
    otherwise be a sliver as narrow as that distance, and the outline's points (affine fits of
    their ties, the welded ones drawn at their pair's midpoint) wander past such a particle as
    soon as the cloth folds sharply at the seam: the sliver inverts and the welded mesh crosses
    itself where no particle passed through cloth (GarmentCode's s016: a skirt panel's top row
    1 mm below the waist seam lay in the waistband's band triangles, 0-20 um through them; its
    10 self-crossings were all of that kind). Particles on the outline (a seam along a grid line)
    stay vertices.
  * Cells crossed by the outline loop (a concave corner poking into a cell, or a particle lying
    between the outline and the chord of two outline points) are not cells of the mesh: the band
    covers their part inside the outline. A particle outside the loop polygon is then not a mesh
    vertex (its particle still exists in the simulation).
- Orientation: every triangle is counter-clockwise in the piece's (u, v) plane, whichever way the
  pattern file wrote the outline (PieceGeom.ccw only tells the file order), so normals point to
  the piece's outside (+z of the piece plane, engine.geometry.place preserves it).

A live viewer takes `topo = mesh_topology(model)` once and each frame only `topo.positions(x, xe)`.

Its own module so that the exporter (engine.export) and the welded topology (engine.weld) both use it
without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import shapely

from . import tension

SNAP_TOL_M = 1e-7  # corners of band triangles must lie this close to a point of the piece
COVER_TOL_M = 1e-8  # a cell counts as inside the outline polygon buffered by this much
MIN_AREA_REL = 1e-10  # triangles smaller than this x b^2 are degenerate and dropped
SLIVER_REL = 0.5  # x b: a node this close to the outline, but not on it, is no mesh vertex (module doc)



@dataclass
class MeshTopology:
    """Static faces of a model's garment mesh and where each vertex comes from.

    Vertex v is grid particle vertex_particle[v] (global index i * W + j) when that is >= 0, else
    embedded point vertex_embedded[v]. Particle vertices come first (ascending), then embedded ones.
    """

    faces: np.ndarray  # (F, 3) int64, counter-clockwise in the piece plane
    face_piece: np.ndarray  # (F,) piece index of each face
    vertex_particle: np.ndarray  # (V,) int64, -1 for embedded vertices
    vertex_embedded: np.ndarray  # (V,) int64, -1 for particle vertices
    particle_vertex: np.ndarray  # (H*W,) vertex of each particle, -1 if not in the mesh
    embedded_vertex: np.ndarray  # (k,) vertex that draws each embedded point (may be a particle's), -1 if none
    n_cell_faces: int
    n_band_faces: int
    warnings: list[str] = field(default_factory=list)
    # welded topologies (engine.weld): vertex mix_vertex[i] is the sum of mix_weight[i] x point
    # mix_point[i] (particle g, or H*W + embedded e) over its terms; its vertex_particle /
    # vertex_embedded is then only its first point
    mix_vertex: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    mix_point: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    mix_weight: np.ndarray = field(default_factory=lambda: np.zeros(0))
    welded_seams: tuple[int, ...] = ()
    welded_slots: int = 0  # vertices saved by the weld (pieces' vertices + split ones - welded vertices)

    @property
    def n_vertices(self) -> int:
        return len(self.vertex_particle)

    @property
    def n_particle_vertices(self) -> int:
        return int((self.vertex_particle >= 0).sum())

    def positions(self, x: np.ndarray, xe: np.ndarray) -> np.ndarray:
        """(V, 3) vertex positions from particle positions x (H*W, 3) and embedded points xe (k, 3)."""
        n = self.n_particle_vertices
        x, xe = np.asarray(x).reshape(-1, 3), np.asarray(xe).reshape(-1, 3)
        out = np.empty((self.n_vertices, 3))
        out[:n] = x[self.vertex_particle[:n]]
        out[n:] = xe[self.vertex_embedded[n:]]
        if len(self.mix_vertex):
            self._mix(out, x, xe)
        return out

    def _mix(self, out: np.ndarray, pp: np.ndarray, pe: np.ndarray) -> None:
        """Overwrite the welded vertices' rows of out (V, c) by their weighted points."""
        N = len(pp)
        mp = self.mix_point
        src = np.where((mp < N)[:, None], pp[np.minimum(mp, N - 1)], pe[np.clip(mp - N, 0, max(len(pe) - 1, 0))])
        rows = np.unique(self.mix_vertex)
        acc = np.zeros((len(out),) + out.shape[1:])
        np.add.at(acc, self.mix_vertex, src.astype(np.float64) * self.mix_weight.reshape((-1,) + (1,) * (src.ndim - 1)))
        if np.issubdtype(out.dtype, np.integer):
            out[rows] = np.clip(np.rint(acc[rows]), np.iinfo(out.dtype).min, np.iinfo(out.dtype).max)
        else:
            out[rows] = acc[rows]

    def values(self, per_particle: np.ndarray, per_embedded: np.ndarray) -> np.ndarray:
        """Per-vertex values (V, ...) from per-particle (H*W, ...) and per-embedded-point (k, ...) ones."""
        pp, pe = np.asarray(per_particle), np.asarray(per_embedded)
        n = self.n_particle_vertices
        out = np.concatenate([pp[self.vertex_particle[:n]], pe[self.vertex_embedded[n:]]], axis=0)
        if len(self.mix_vertex):
            self._mix(out, pp, pe)
        return out


def mesh_topology(model) -> MeshTopology:
    """The model's static mesh topology (built on first use, kept on the Model: Model.topology)."""
    return model.topology


def _rest_uv_embedded(model) -> np.ndarray:
    """Rest position in the piece plane of every embedded point: sum w uv of its grid particles."""
    return tension.embedded_values(model, model.uv.reshape(-1, 2))


def _ring_with_points(ring: np.ndarray, tree: shapely.STRtree, pts: np.ndarray, tol: float) -> np.ndarray:
    """Closed ring coords (n + 1, 2) with every point of `pts` lying on one of its segments inserted."""
    a, b = ring[:-1], ring[1:]
    segs = shapely.linestrings(np.stack([a, b], axis=1))
    si, pj = tree.query(segs, predicate="dwithin", distance=tol)
    d = b - a
    L2 = (d * d).sum(axis=1)
    t = ((pts[pj] - a[si]) * d[si]).sum(axis=1) / np.where(L2[si] > 0, L2[si], 1.0)
    Ls = np.sqrt(L2[si])
    inner = (t * Ls > tol) & ((1.0 - t) * Ls > tol)
    si, t, pj = si[inner], t[inner], pj[inner]
    seg_all = np.concatenate([np.arange(len(a)), si])
    t_all = np.concatenate([np.zeros(len(a)), t])
    xy = np.concatenate([a, pts[pj]])
    order = np.lexsort((t_all, seg_all))
    out = xy[order]
    return np.vstack([out, out[:1]])


def _polygon_parts(g) -> list:
    if g is None or g.is_empty:
        return []
    if isinstance(g, shapely.Polygon):
        return [g]
    if hasattr(g, "geoms"):
        out = []
        for h in g.geoms:
            out += _polygon_parts(h)
        return out
    return []


def _cells_union(ci: np.ndarray, cj: np.ndarray):
    """Union of unit cells (ci, cj) in grid-index space: each row's runs of consecutive cells as one
    strip first. Integer coordinates make the overlay exact (in the rotated piece plane GEOS can
    lose strips whose shared edges are collinear only to rounding)."""
    o = np.lexsort((cj, ci))
    ci, cj = ci[o], cj[o]
    start = np.ones(len(ci), dtype=bool)
    start[1:] = (ci[1:] != ci[:-1]) | (cj[1:] != cj[:-1] + 1)
    s = np.nonzero(start)[0]
    e = np.append(s[1:], len(ci)) - 1
    return shapely.union_all(shapely.box(cj[s], ci[s], cj[e] + 1, ci[s] + 1))


def _loop_polygon(name: str, ids: np.ndarray, coords: np.ndarray, warnings: list[str]):
    """The outline loop's polygon in grid-index space (repaired if it touches itself), or None."""
    if len(ids) < 3:
        return None
    poly = shapely.Polygon(coords)
    if not poly.is_valid:
        poly = shapely.union_all(_polygon_parts(shapely.make_valid(poly)))
        warnings.append(f"piece {name!r}: outline loop polygon was invalid (self-touching); repaired")
    if poly.is_empty or poly.area <= 0:
        return None
    return poly


def _near_outline(poly, live: np.ndarray, snap: float) -> np.ndarray:
    """(ny, nx) bool, grid-index space: the live nodes closer than SLIVER_REL cells to the outline
    loop but not on it (beyond snap of every segment): a sliver of band would join them to it."""
    near = np.zeros(live.shape, dtype=bool)
    if not SLIVER_REL > 0.0:
        return near
    rings = [np.asarray(r.coords) for g in _polygon_parts(poly) for r in [g.exterior, *g.interiors]]
    segs = shapely.linestrings(np.concatenate([np.stack([r[:-1], r[1:]], axis=1) for r in rings]))
    i, j = np.nonzero(live)
    pts = shapely.points(j.astype(np.float64), i.astype(np.float64))
    pk, sk = shapely.STRtree(segs).query(pts, predicate="dwithin", distance=SLIVER_REL)
    d = shapely.distance(pts[pk], segs[sk])
    near[i[pk[d < SLIVER_REL]], j[pk[d < SLIVER_REL]]] = True
    near[i[pk[d <= snap]], j[pk[d <= snap]]] = False  # on the outline: a vertex of its ring
    return near


def _band_part_faces(name: str, g, tree: shapely.STRtree, cand: np.ndarray, cxy: np.ndarray, snap: float,
                     min_area: float, warnings: list[str]) -> Optional[np.ndarray]:
    """The triangles (point ids from cand) of one polygon g of the band, or None."""
    shell = _ring_with_points(np.asarray(g.exterior.coords), tree, cxy, snap)
    holes = [_ring_with_points(np.asarray(r.coords), tree, cxy, snap) for r in g.interiors]
    g2 = shapely.Polygon(shell, holes)
    # the outline may pass exactly through a grid particle that is also a corner of the cells:
    # with that particle inserted the ring touches itself there; split it into valid parts
    subs = [g2] if g2.is_valid else [h for h in _polygon_parts(shapely.make_valid(g2)) if h.area > min_area]
    tg = []
    for h in subs:
        try:
            tg += _polygon_parts(shapely.constrained_delaunay_triangles(h))
        except shapely.errors.GEOSException as exc:  # pragma: no cover - defensive
            warnings.append(f"piece {name!r}: band triangulation failed ({exc}); "
                            f"used an unconstrained Delaunay triangulation of its points")
            tg += _polygon_parts(shapely.delaunay_triangles(shapely.multipoints(shapely.get_coordinates(h))))
    if not tg:
        return None
    xy = shapely.get_coordinates(tg).reshape(len(tg), 4, 2)[:, :3]
    # keep triangles inside the band (centroid test) and not degenerate
    cen = xy.mean(axis=1)
    ok = shapely.contains_xy(g2.buffer(snap), cen[:, 0], cen[:, 1])
    e1, e2 = xy[:, 1] - xy[:, 0], xy[:, 2] - xy[:, 0]
    ok &= 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]) > min_area
    xy = xy[ok]
    if not len(xy):
        return None
    (qi, ti), dist = tree.query_nearest(shapely.points(xy.reshape(-1, 2)), return_distance=True,
                                        all_matches=False)
    hit = np.full(len(xy) * 3, -1, dtype=np.int64)
    dd = np.full(len(xy) * 3, np.inf)
    hit[qi] = ti
    dd[qi] = dist
    bad = (dd > snap).reshape(-1, 3).any(axis=1)
    if bad.any():
        warnings.append(f"piece {name!r}: {int(bad.sum())} band triangle(s) with a corner on no point "
                        f"(> {SNAP_TOL_M:g} m) dropped")
    return cand[np.where(hit >= 0, hit, 0)].reshape(-1, 3)[~bad]


def _piece_faces(model, p: int, emb_uv: np.ndarray, rep: np.ndarray, warnings: list[str]
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(cell faces, band faces) of piece p as (n, 3) arrays of point ids (particle g or N + e).

    Works in the piece's grid-index space (column j, row i; x = j, y = i), where grid particles have
    exact integer coordinates: the map from the piece plane is a rotation, shift and scale by 1 / b
    (engine.discretize: uv = (origin + b (j, i)) @ frame.T), so containment and orientation are
    those of the piece plane and tolerances are divided by b.
    """
    info = model.pieces[p]
    H, W = model.H, model.W
    N = H * W
    ny, nx = info.shape
    c0 = info.col0
    grid = info.grid
    b = grid.cell
    live = (model.piece_id[:ny, c0:c0 + nx] == p) & (model.mass[:ny, c0:c0 + nx] > 0)
    gidx = (np.arange(ny)[:, None] * W + c0 + np.arange(nx)[None, :])
    snap, cover_tol, min_area = SNAP_TOL_M / b, COVER_TOL_M / b, MIN_AREA_REL
    emb_ij = ((emb_uv @ grid.frame) - grid.origin) / b  # (x = j, y = i) of every embedded point

    def coords_of(q: np.ndarray) -> np.ndarray:
        qp = np.minimum(q, N - 1)
        node = np.stack([qp % W - c0, qp // W], axis=1).astype(np.float64)
        if not len(emb_ij):
            return node
        return np.where((q < N)[:, None], node, emb_ij[np.clip(q - N, 0, len(emb_ij) - 1)])

    # ---- the outline loop polygon (rest positions, representatives, consecutive duplicates removed)
    loop = np.asarray(info.loop, dtype=np.int64)
    ids = rep[N + loop] if len(loop) else np.zeros(0, np.int64)
    if len(ids):
        keep = ids != np.roll(ids, 1)
        if not keep.any():
            keep[0] = True
        ids = ids[keep]
    poly = _loop_polygon(info.name, ids, coords_of(ids), warnings)
    # ---- complete cells inside the loop polygon
    cm = live[:-1, :-1] & live[:-1, 1:] & live[1:, :-1] & live[1:, 1:]
    ci, cj = np.nonzero(cm)
    if len(ci) and poly is not None:
        cover = poly.buffer(cover_tol, join_style="mitre")
        shapely.prepare(cover)
        inside = shapely.covered_by(shapely.box(cj, ci, cj + 1, ci + 1), cover)
        near = _near_outline(poly, live, snap)
        inside &= ~(near[ci, cj] | near[ci, cj + 1] | near[ci + 1, cj] | near[ci + 1, cj + 1])
        live = live & ~near  # neither a cell corner nor a corner of the band
    else:  # no outline loop (a piece without embedded points): every complete cell
        inside = np.ones(len(ci), dtype=bool)
    ci, cj = ci[inside], cj[inside]
    cq = np.stack([gidx[ci, cj], gidx[ci, cj + 1], gidx[ci + 1, cj + 1], gidx[ci + 1, cj]], axis=1)
    cell_faces = np.concatenate([cq[:, [0, 1, 2]], cq[:, [0, 2, 3]]]) if len(cq) else np.zeros((0, 3), np.int64)
    if poly is None:
        return cell_faces, np.zeros((0, 3), np.int64)
    # ---- the band: loop polygon minus the cells
    band = poly.difference(_cells_union(ci, cj)) if len(ci) else poly
    parts = [g for g in _polygon_parts(band) if g.area > min_area]
    if not parts:
        return cell_faces, np.zeros((0, 3), np.int64)
    # candidate points: this piece's live particles and its embedded points' representatives
    cand = np.unique(np.concatenate([gidx[live], np.unique(rep[N + loop])]))
    cxy = coords_of(cand)
    tree = shapely.STRtree(shapely.points(cxy))
    tris = [t for t in (_band_part_faces(info.name, g, tree, cand, cxy, snap, min_area, warnings) for g in parts)
            if t is not None]
    band_faces = np.concatenate(tris) if tris else np.zeros((0, 3), np.int64)
    if len(band_faces):
        distinct = ((band_faces[:, 0] != band_faces[:, 1]) & (band_faces[:, 1] != band_faces[:, 2])
                    & (band_faces[:, 0] != band_faces[:, 2]))
        band_faces = band_faces[distinct]
    return cell_faces, band_faces


def build_topology(model) -> MeshTopology:
    """Compute the static mesh topology of a model (use mesh_topology for the cached one)."""
    H, W = model.H, model.W
    N = H * W
    k = len(model.pts.uv)
    emb_uv = _rest_uv_embedded(model)
    uv_flat = model.uv.reshape(-1, 2)
    live_flat = model.mass.reshape(-1) > 0
    pid_flat = model.piece_id.reshape(-1)
    # representative id of every point: particles are their own; an embedded point maps to a
    # particle of its piece at the same rest position, else to the first embedded point there
    rep = np.arange(N + k, dtype=np.int64)
    for p in range(len(model.pieces)):
        sel = np.nonzero(model.pts.piece == p)[0]
        if not len(sel):
            continue
        pg = np.nonzero(live_flat & (pid_flat == p))[0]
        ptree = shapely.STRtree(shapely.points(uv_flat[pg]))
        (qi, ti), dist = ptree.query_nearest(shapely.points(emb_uv[sel]), return_distance=True, all_matches=False)
        on_particle = np.zeros(len(sel), dtype=bool)
        close = dist <= SNAP_TOL_M
        rep[N + sel[qi[close]]] = pg[ti[close]]
        on_particle[qi[close]] = True
        rest = sel[~on_particle]
        if len(rest) > 1:
            etree = shapely.STRtree(shapely.points(emb_uv[rest]))
            a, c = etree.query(shapely.points(emb_uv[rest]), predicate="dwithin", distance=SNAP_TOL_M)
            first = np.arange(len(rest))
            np.minimum.at(first, a, c)
            rep[N + rest] = N + rest[first]
    warnings: list[str] = []
    cell_f, band_f, fp_c, fp_b = [], [], [], []
    for p in range(len(model.pieces)):
        cf, bf = _piece_faces(model, p, emb_uv, rep, warnings)
        cell_f.append(cf)
        band_f.append(bf)
        fp_c.append(np.full(len(cf), p))
        fp_b.append(np.full(len(bf), p))
    faces_id = np.concatenate(cell_f + band_f).astype(np.int64).reshape(-1, 3)
    face_piece = np.concatenate(fp_c + fp_b).astype(np.int64)
    n_cell = int(sum(len(c) for c in cell_f))
    # orientation: counter-clockwise in the piece plane
    all_uv = np.concatenate([uv_flat, emb_uv])
    t = all_uv[faces_id]
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    cw = (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]) < 0
    faces_id[cw] = faces_id[cw][:, [0, 2, 1]]
    # compact vertex numbering: used particles (ascending), then used embedded points (ascending)
    used = np.unique(faces_id)
    remap = np.full(N + k, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    faces = remap[faces_id]
    vp = np.where(used < N, used, -1)
    ve = np.where(used >= N, used - N, -1)
    particle_vertex = remap[:N].copy()
    embedded_vertex = remap[rep[N:]] if k else np.zeros(0, np.int64)
    return MeshTopology(faces=faces, face_piece=face_piece, vertex_particle=vp, vertex_embedded=ve,
                        particle_vertex=particle_vertex, embedded_vertex=embedded_vertex,
                        n_cell_faces=n_cell, n_band_faces=len(faces) - n_cell, warnings=warnings)
