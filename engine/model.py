"""The compiled Model: every static array the step kernels read, built once from a pattern.

Layout (the reason for it: stencil kernels). All pieces' grids are packed side by side into one
(H, W) atlas, one dead column between pieces; a particle's global index is i * W + j. Dead nodes
have zero mass and zero link stiffness, so kernels need no per-piece logic. Links are stored as
per-node stiffness maps (kx: node -> right neighbour, ky: -> upper neighbour, kd1: -> upper right,
kd2: -> upper left, kbx/kby: second difference centred on the node), with the rest length b per
node. Bonding particles and hem points are embedded points (see engine.seams).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from . import kernels
from .discretize import PieceGrid, discretize_piece, with_area
from .material import LatticeStiffness, lattice_for
from .pattern import PatternGeom
from .seams import TIE_RADIUS, Embedding, SeamPoints, embed_pattern
from .state import State

SEED_JITTER_M = 1e-5  # seeded perturbation of the start positions (Model.state): breaks exact symmetry only


@dataclass
class PieceInfo:
    name: str
    col0: int  # first atlas column
    shape: tuple[int, int]
    grid: PieceGrid
    lattice: LatticeStiffness
    area: float  # polygon area, m^2
    mass: float  # kg
    loop: np.ndarray  # embedded point indices around the outline, in arc-length order


@dataclass
class SeamChains:
    """The seam lines: consecutive bonding particles of one side of a seam, linked (a -> b).

    Both sides of an eased seam (their lengths differ: both are pulled to R_s), one side of an
    equal seam (the stitch thread, `thread` True; SimOptions.seam_thread can leave those out)."""

    a: np.ndarray  # (C,) embedded point indices
    b: np.ndarray
    seam: np.ndarray  # (C,) seam index
    side: np.ndarray  # (C,) 0 or 1
    thread: np.ndarray  # (C,) bool: an equal seam's thread


@dataclass
class Model:
    """Static, built once, never written: its arrays are read-only (a run's changing values live in
    a State, `model.state(seed)`; derived static data is built once, on first use). Shapes: grid
    arrays (H, W); per-particle (N,) with N = H * W. `replaced(**arrays)` gives an edited copy."""

    name: str
    H: int
    W: int
    join: str  # "bonding" or "naive"
    rest: np.ndarray  # (H, W) rest length b of links starting at the node
    mass: np.ndarray  # (H, W) kg
    inv_mass: np.ndarray  # (H, W) 1/kg, 0 for dead nodes
    kx: np.ndarray
    ky: np.ndarray
    kd1: np.ndarray
    kd2: np.ndarray
    kbx: np.ndarray  # bending along the weft (triples along a row)
    kby: np.ndarray  # bending along the warp (triples along a column)
    stiffening: np.ndarray  # (H, W, 2) tangent stiffness ratio at 16.7 % strain: weft, warp
    friction: np.ndarray  # (H, W) Coulomb coefficient against the body
    area: np.ndarray  # (H, W) m^2 each particle represents
    piece_id: np.ndarray  # (H, W) int, -1 dead
    uv: np.ndarray  # (H, W, 2) rest position in the piece plane
    x0: np.ndarray  # (H, W, 3) placed rest position, world
    is_edge: np.ndarray  # (H, W) bool
    emb: Embedding  # embedded points (bonding + hem)
    pts: SeamPoints
    emb_x0: np.ndarray  # (k, 3) placed rest positions of embedded points
    pieces: list[PieceInfo]
    seam_names: list[str]
    seam_pieces: list[tuple[int, int]]
    warnings: list[str] = field(default_factory=list)
    placement_warnings: list[str] = field(default_factory=list)  # the placement moved (engine.ringfit)
    retie_corners: bool = False  # built with least-spread ties at far-extrapolated corners (engine/tiespread.py)

    def __post_init__(self) -> None:
        for obj in (self, self.emb, self.pts):
            _read_only(*(getattr(obj, f.name) for f in dataclasses.fields(obj)))
        _read_only(*(p.loop for p in self.pieces))

    def replaced(self, **changes) -> "Model":
        """A new Model with some fields replaced (a bench scaling the stiffness, a test editing the
        masses); its derived data is built afresh."""
        return dataclasses.replace(self, **changes)

    def state(self, seed: int = 0) -> State:
        """The initial State: at rest at x0 (with `seed`, each live particle moved by a seeded
        N(0, SEED_JITTER_M) offset per axis), every seam open, sewing (draping if there are no seams)."""
        N = self.H * self.W
        x = np.ascontiguousarray(self.x0.reshape(N, 3).copy())
        if seed:
            rng = np.random.default_rng(seed)
            live = (self.mass > 0).reshape(N)
            x[live] += rng.normal(0.0, SEED_JITTER_M, size=(int(live.sum()), 3))
        P = len(self.pts.pair_a)
        return State(x=x, v=np.zeros((N, 3)), welded=np.zeros(P, np.uint8), lam_pair=np.zeros((P, 3)),
                     lam_chain=np.zeros(len(self.seam_chains.a)), hinge_rest=np.full(P, -1.0),
                     stage="sew" if P else "drape", sew_end="" if P else "no seams")

    @cached_property
    def spans(self) -> tuple[np.ndarray, np.ndarray]:
        """The rows' runs of nodes the step's grid passes visit (kernels.row_spans): grid_forces_soa,
        grid_normals and leapfrog walk only these. Every live node, every particle with an inverse
        mass and every node a link or bending stencil starts at (build_model makes those live anyway)."""
        owners = (self.rest > 0) | (self.inv_mass > 0)
        for k in (self.kx, self.ky, self.kd1, self.kd2, self.kbx, self.kby):
            owners = owners | (k != 0)
        return _read_only(*kernels.row_spans(owners))

    @cached_property
    def seam_chains(self) -> SeamChains:
        """The seam lines (SeamChains), in seam order, each side's links in seam order."""
        pts = self.pts
        parts: list[tuple] = []
        for s in range(len(self.seam_names)):
            eased = max(pts.seam_R[s]) / pts.seam_Rs[s] > 1.0 + 1e-9
            for side in ((0, 1) if eased else (0,)):
                sel = pts.side_points(s, side)
                n = len(sel) - 1
                parts.append((sel[:-1], sel[1:], np.full(n, s), np.full(n, side), np.full(n, not eased)))
        dts = (np.int64, np.int64, np.int64, np.int64, bool)
        cols = [np.concatenate(c).astype(dt) for c, dt in zip(zip(*parts), dts)] if parts else \
            [np.zeros(0, dt) for dt in dts]
        return SeamChains(*_read_only(*cols))

    @cached_property
    def seam_hinges(self):
        """The bending stencils across the seams (engine.seamhinge.SeamHinges), built on first use."""
        from .seamhinge import build_hinges
        h = build_hinges(self)
        _read_only(h.pair, h.idx, h.w, h.k)
        return h

    @cached_property
    def outline_pairs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(point e, grid particle t, designed distance |uv_e - uv_t|): the outline deviation's
        references (engine.metrics). t runs over the edge particles of e's piece within TIE_RADIUS
        cells of e's designed position that e sees (none across a dart or slit), and always includes
        e's first tie (the nearest one it sees)."""
        import shapely
        pts = self.pts
        uv = self.uv.reshape(-1, 2)
        edge = (self.is_edge & (self.mass > 0)).reshape(-1)
        pid = self.piece_id.reshape(-1)
        E, T = [], []
        for p, info in enumerate(self.pieces):
            sel = np.nonzero(pts.piece == p)[0]
            cand = np.nonzero(edge & (pid == p))[0]
            if not len(sel) or not len(cand):
                continue
            tree = shapely.STRtree(shapely.points(uv[cand]))
            q = shapely.points(pts.uv[sel])
            a, c = tree.query(q, predicate="dwithin", distance=TIE_RADIUS * info.grid.cell * (1 + 1e-9))
            (na, nc) = tree.query_nearest(q, all_matches=False)
            pair = np.stack([np.concatenate([sel[a], sel[na]]), np.concatenate([cand[c], cand[nc]])], axis=1)
            # only particles on e's own side of every cut (seen from e, as its ties), and its first tie
            pair = pair[info.grid.visible(pts.uv[pair[:, 0]], uv[pair[:, 1]])]
            pair = np.unique(np.vstack([pair, np.stack([sel, self.emb.idx[sel, 0]], axis=1)]), axis=0)
            E.append(pair[:, 0])
            T.append(pair[:, 1])
        e = np.concatenate(E) if E else np.zeros(0, np.int64)
        t = np.concatenate(T) if T else np.zeros(0, np.int64)
        d0 = np.linalg.norm(pts.uv[e] - uv[t], axis=1) if len(e) else np.zeros(0)
        return _read_only(e.astype(np.int64), t.astype(np.int64), d0)

    @cached_property
    def topology(self):
        """The static mesh of the pieces (engine.topology.MeshTopology): each piece's own vertices."""
        from .topology import build_topology
        return build_topology(self)

    @cached_property
    def _welded(self) -> dict:
        """The welded topologies built so far, by seam set (Model.welded_topology)."""
        return {}

    def welded_topology(self, seams: tuple[int, ...]):
        """The mesh topology with these seams welded (engine.weld), built once per seam set."""
        key = tuple(sorted({int(s) for s in seams}))
        if key not in self._welded:
            from .weld import weld
            self._welded[key] = weld(self, self.topology, key) if key else self.topology
        return self._welded[key]

    @property
    def n_particles(self) -> int:
        return int((self.inv_mass > 0).sum())

    def link_count(self) -> dict[str, int]:
        """Links by kind (structural, shear, bending) plus seam pairs and ties."""
        c = {
            "structural": int((self.kx > 0).sum() + (self.ky > 0).sum()),
            "shear": int((self.kd1 > 0).sum() + (self.kd2 > 0).sum()),
            "bending": int((self.kbx > 0).sum() + (self.kby > 0).sum()),
            "seam_pairs": int(len(self.pts.pair_a)),
            "ties": int(self.emb.n_ties[self.pts.seam >= 0].sum()),
        }
        c["total"] = sum(c.values())
        return c

    def summary(self) -> str:
        lc = self.link_count()
        lines = [f"model {self.name!r}: {self.n_particles:,} particles on a {self.H} x {self.W} atlas, "
                 f"{lc['structural']:,} structural + {lc['shear']:,} shear + {lc['bending']:,} bending links, "
                 f"{len(self.seam_names)} seams, {len(self.pts.pair_a):,} bonding pairs ({self.join} join), "
                 f"{lc['ties']:,} ties, mass {self.mass.sum() * 1e3:.1f} g"]
        for p in self.pieces:
            n = int(p.grid.mask.sum())
            lines.append(f"  {p.name:16s} {p.shape[0]:4d} x {p.shape[1]:<4d} grid, {n:6,d} particles, "
                         f"{int(p.grid.edge().sum()):5,d} edge, area {p.area * 1e4:8.1f} cm^2, mass {p.mass * 1e3:7.2f} g, "
                         f"k warp/weft/shear {p.lattice.ky:.0f}/{p.lattice.kx:.0f}/{p.lattice.kd:.0f} N/m")
        for s, name in enumerate(self.seam_names):
            ls, Rs, n = self.pts.seam_ls[s], self.pts.seam_Rs[s], self.pts.seam_n[s]
            a, b = self.seam_pieces[s]
            lines.append(f"  seam {name:20s} {self.pieces[a].name} <-> {self.pieces[b].name}: N_s = {n}, "
                         f"l_s = {ls * 100:.2f} cm, R_s = {Rs * 1000:.2f} mm")
        return "\n".join(lines)


def _read_only(*arrays):
    """Mark the numpy arrays among `arrays` read-only; returns them as a tuple."""
    for a in arrays:
        if isinstance(a, np.ndarray):
            a.flags.writeable = False
    return arrays


def _structural_weights(links: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-link share of stiffness: (#complete adjacent cells) / 2, at least 1/2; and cell mask.

    links: PieceGrid.links (made links only, none across a cut). A cell is complete when its four
    sides and both diagonals are made: a cell that spans a cut is no fabric and carries no shear."""
    lx, ly, l1, l2 = links
    ny, nx = lx.shape
    cell = lx[:-1, :-1] & lx[1:, :-1] & ly[:-1, :-1] & ly[:-1, 1:] & l1[:-1, :-1] & l2[:-1, 1:]  # (ny-1, nx-1)
    cp = np.pad(cell, 1).astype(np.float64)  # cp[i+1, j+1] = cell(i, j)
    # x link (i,j)-(i,j+1): cells (i-1, j) and (i, j)
    hx = np.zeros((ny, nx))
    hx[:, :-1] = (cp[0:ny, 1:nx] + cp[1:ny + 1, 1:nx]) / 2
    hx = np.where(lx, np.maximum(hx, 0.5), 0.0)
    hy = np.zeros((ny, nx))
    hy[:-1, :] = (cp[1:ny, 0:nx] + cp[1:ny, 1:nx + 1]) / 2
    hy = np.where(ly, np.maximum(hy, 0.5), 0.0)
    return hx, hy, cell


def _bending_stencils(links: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Second-difference stencils centred on (i, j): along a row where both x links beside the node
    are made, along a column where both y links are (so no stencil spans a cut)."""
    lx, ly = links[0], links[1]
    ny, nx = lx.shape
    bx = np.zeros((ny, nx))
    bx[:, 1:-1] = lx[:, :-2] & lx[:, 1:-1]
    by = np.zeros((ny, nx))
    by[1:-1, :] = ly[:-2, :] & ly[1:-1, :]
    return bx, by


def build_model(pat: PatternGeom, join: str = "bonding", retie_corners: bool = False) -> Model:
    """Discretise every piece, place the bonding particles, tie them, and pack the arrays.
    retie_corners: the bonding particles the paper's ties extrapolate far get least-spread ties
    (engine/tiespread.py)."""
    if join not in ("bonding", "naive"):
        raise ValueError(f"join must be 'bonding' or 'naive', not {join!r}")
    # validation's grids and ties where they are this build's (the default join, no re-ties): ~0.1-0.3 s
    built = pat.built if join == "bonding" and not retie_corners and pat.built is not None \
        and pat.built.fits(pat) else None
    grids = [discretize_piece(pg) for pg in pat.pieces] if built is None else \
        [with_area(g, pg) for g, pg in zip(built.grids, pat.pieces)]
    H = max(g.shape[0] for g in grids)
    W = sum(g.shape[1] + 1 for g in grids)
    z = lambda *s: np.zeros((H, W) + s)  # noqa: E731
    rest, mass, area = z(), z(), z()
    kx, ky, kd1, kd2, kbx, kby = z(), z(), z(), z(), z(), z()
    stiff, fric = z(2), z()
    uv, x0 = z(2), z(3)
    piece_id = np.full((H, W), -1, dtype=np.int64)
    is_edge = np.zeros((H, W), dtype=bool)
    gidx = np.arange(H * W).reshape(H, W)
    infos: list[PieceInfo] = []
    col = 0
    for pg, g in zip(pat.pieces, grids):
        ny, nx = g.shape
        sl = (slice(0, ny), slice(col, col + nx))
        lat = lattice_for(pg.fabric, g.cell)
        m = g.mask
        hx, hy, cell = _structural_weights(g.links)
        rest[sl] = np.where(m, g.cell, 0.0)
        area[sl] = g.area
        mass[sl] = g.area * pg.fabric.areal_density
        kx[sl] = lat.kx * hx
        ky[sl] = lat.ky * hy
        d1 = np.zeros((ny, nx))
        d1[:-1, :-1] = cell * lat.kd  # (i,j)-(i+1,j+1) lies in cell (i,j)
        kd1[sl] = d1
        d2 = np.zeros((ny, nx))
        d2[:-1, 1:] = cell * lat.kd  # (i,j)-(i+1,j-1) lies in cell (i,j-1)
        kd2[sl] = d2
        bx, by = _bending_stencils(g.links)
        kbx[sl] = bx * lat.kb_weft
        kby[sl] = by * lat.kb_warp
        stiff[sl] = np.where(m[..., None], [[[pg.fabric.stiffening_weft, pg.fabric.stiffening_warp]]], 0.0)
        fric[sl] = np.where(m, pg.fabric.friction, 0.0)
        piece_id[sl] = np.where(m, pg.index, -1)
        uv[sl] = g.uv
        x0[sl] = pg.to_world(g.uv.reshape(-1, 2)).reshape(ny, nx, 3) * m[..., None]
        is_edge[sl] = g.edge()
        infos.append(PieceInfo(name=pg.name, col0=col, shape=(ny, nx), grid=g, lattice=lat,
                               area=pg.polygon.area, mass=float(mass[sl].sum()), loop=np.zeros(0, np.int64)))
        col += nx + 1
    naive = join == "naive"
    piece_idx = [gidx[:i.shape[0], i.col0:i.col0 + i.shape[1]] for i in infos]
    pts, emb = embed_pattern(pat, grids, piece_idx, naive, retie=retie_corners) if built is None else \
        (built.pts, built.embedding(piece_idx))
    emb_x0 = np.zeros((len(pts.uv), 3))
    for pi, (pg, info) in enumerate(zip(pat.pieces, infos)):
        sel = np.nonzero(pts.piece == pi)[0]
        if len(sel):
            emb_x0[sel] = pg.to_world(pts.uv[sel])
        info.loop = sel[np.lexsort((pts.seam[sel], pts.s[sel]))]
    # naive join sews grid particles: their "rest" position is the grid particle's
    if naive:
        flat = x0.reshape(-1, 3)
        bond = pts.seam >= 0
        emb_x0[bond] = flat[emb.idx[bond, 0]]
    inv_mass = np.where(mass > 0, 1.0 / np.where(mass > 0, mass, 1.0), 0.0)
    return Model(name=pat.name, H=H, W=W, join=join, rest=rest, mass=mass, inv_mass=inv_mass, kx=kx, ky=ky,
                 kd1=kd1, kd2=kd2, kbx=kbx, kby=kby, stiffening=stiff, friction=fric, area=area,
                 piece_id=piece_id, uv=uv, x0=x0, is_edge=is_edge, emb=emb, pts=pts, emb_x0=emb_x0,
                 pieces=infos, seam_names=[s.name for s in pat.seams],
                 seam_pieces=[(s.a.piece, s.b.piece) for s in pat.seams],
                 warnings=[str(w) for w in pat.warnings], placement_warnings=list(pat.placement_warnings),
                 retie_corners=retie_corners)
