"""Bonding particles on the exact outline, their ties to the grid, and the naive baseline
(docs/METHOD.md section 3).

For a seam joining stretch l^I of piece I with stretch l^II of piece II, with cells b^I, b^II:
    R^p = min(b^I, b^II) * l^p / max(l^I, l^II)
and the n-th bonding particle of side p sits at arc length R^p (n - 1) from the seam's start, on the
exact (flattened) outline. Both sides carry the same count N_s.

Rounding: when l_max / b_min is not a whole number we round the number of intervals UP,
M = ceil(l_max / b_min), N_s = M + 1, and space by R^p = l^p / M. This is the paper's R^p when
l_max / b_min is whole and otherwise the nearest smaller spacing that puts bonding particles
exactly on both ends of the seam (no end is left unrepresented, no spacing exceeds the paper's).

Ties: each bonding particle is tied rigidly to the edge particles of its piece within 1.5 b^p
that it sees: the segment from the bonding particle to a tie stays inside the piece, so the two
legs of a dart, or the two sides of a slit, are tied only to the fabric on their own side (a tie
across the cut would weld the legs into one rigid body and the dart could not close).
"Rigid" is implemented as an embedding: the bonding particle is an affine combination
x_bond = sum_t w_t x_t of its tied particles, with weights that reproduce its rest position
exactly (sum w_t = 1, sum w_t X_t = X_bond, distance-weighted least norm). It has no degrees of
freedom of its own; forces on it are passed to its ties by the same weights (virtual work), so the
piece keeps its size and the bonding particle stays where the outline is. When the ties are
collinear (a straight, grid-aligned edge) the affine frame is completed with the nearest other
visible particles (within 2.5 b) -- they are "frame" particles, not ties; at an acute corner, ever
wider frames (up to 4 b beyond the nearest particle), and last the nearest particle off the ties'
line whatever its distance (see _frame). Where no visible edge particle lies within 1.5 b (a
corner, a strip or a dart tip finer than the cell) the ties are the nearest visible edge particle
and those up to half a cell farther (see _ties), so a pattern never fails for its cell size; the
one refusal left is a point that sees a single line of particles (the piece one node row wide).

Opt-in (Assembly.retie_corners): where those weights spread far (sum |w| > 4: a corner or tip of
the outline past the last grid nodes, ties on one side only) the bonding particle is re-tied to the
particles it sees a little deeper, by the exact affine weights of least spread (engine/tiespread.py);
every other point keeps the paper's ties bit for bit.

Naive joining (the paper's baseline): each bonding particle is replaced by its nearest grid edge
particle (weight 1): the seam then follows the grid's staircase, not the outline.

Outline (hem) points: the non-seam parts of every outline get points at spacing <= b; they carry no
force and serve the exported mesh (boundary band) and the outline metric. They are embedded the same
way (distance-weighted least-norm affine weights, on b) but tied to every live particle they see
within HEM_RADIUS = 2.5 b (the nearest MAX_WEIGHTS), not only to the edge particles within 1.5 b:
where a hem wiggles past the grid (a concave stretch), its edge particles that close can be three
in a thin triangle, whose exact affine weights are large and of both signs, and where the cloth
folds beside the hem such a point is thrown across the fold. Measured (session 12, GarmentCode's
s034 on its final state; physics unchanged): one hem point of right_ftorso had ties (31,87)
-1.01, (30,87) +1.10, (32,88) +0.91 and was drawn 1.53 cells from its nearest tie (0.93 at rest),
0.37 b from a particle two rows away: the band's triangles through the piece's own cells were all
7 of its self-crossings, while every particle pair there stayed 1.0-1.23 b apart (contact held).
With the wider ties: 0 crossings; the hem's outline deviation (p99) 5.2 -> 2.6 mm there, 1.34 ->
1.46 on s024 (max 3.5 -> 3.3), 5.4 -> 5.4 on the pencil dress. Bonding particles keep the paper's
ties (edge particles within 1.5 b): they carry the seam forces, and wider ties would spread them
into the piece.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .discretize import PieceGrid, discretize_piece, linked_layers
from .geom import PatternGeom, PieceGeom, SideGeom
from .tiebatch import Rules, embed_many
from .tiespread import SPREAD_BOUND, SPREAD_REACH, least_spread, spread

TIE_RADIUS = 1.5  # in cells (docs/METHOD.md section 3)
FRAME_RADIUS = 2.5  # in cells, only to complete a collinear tie set
FALLBACK_RADIUS = 4.0  # in cells beyond the nearest particle: frame search at acute corners
MAX_WEIGHTS = 16
HEM_RADIUS = FRAME_RADIUS  # in cells: a hem point's ties are every live particle it sees this close (module doc)


class SeamError(ValueError):
    """A point that cannot be tied to its grid; str() is "where: message"."""

    def __init__(self, where: str, message: str):
        super().__init__(f"{where}: {message}")
        self.where, self.message = where, message


def bonding_count(l1: float, l2: float, b1: float, b2: float) -> int:
    """N_s: the number of bonding particles on each side (see module docstring for rounding)."""
    m = math.ceil(max(l1, l2) / min(b1, b2) - 1e-9)
    return max(m, 1) + 1


def bonding_spacing(l1: float, l2: float, b1: float, b2: float) -> tuple[float, float]:
    """(R^I, R^II) as used: l^p / (N_s - 1); equals min(b) l^p / max(l) when l_max/b_min is whole."""
    m = bonding_count(l1, l2, b1, b2) - 1
    return l1 / m, l2 / m


def side_arclengths(side: SideGeom, n: int, spacing: float) -> np.ndarray:
    """Arc lengths (file vertex order) of the side's n bonding particles."""
    return side.s0 + side.direction * spacing * np.arange(n)


@dataclass
class Embedding:
    """Points that move with the grid: idx/weights into grid particle GLOBAL indices."""

    idx: np.ndarray  # (k, MAX_WEIGHTS) int64, -1 padded
    w: np.ndarray  # (k, MAX_WEIGHTS) float64
    n_ties: np.ndarray  # (k,) number of true ties (edge particles within 1.5 b), first in idx
    retied: np.ndarray | None = None  # (k,) bool: re-tied by least spread (engine/tiespread.py)


def _affine_weights(X: np.ndarray, target: np.ndarray, scale: float) -> np.ndarray | None:
    """Distance-weighted least-norm affine weights w: sum w = 1, sum w X = target; None if degenerate."""
    d2 = ((X - target) ** 2).sum(axis=1) / (scale * scale)
    phi = np.exp(-d2)
    A = np.vstack([X.T - target[:, None], np.ones(len(X))])  # 3 x k; rows: x, y offsets, 1
    c = np.array([0.0, 0.0, 1.0])
    G = (A * phi) @ A.T
    if len(X) < 3:
        return None
    ev = np.linalg.eigvalsh(G)  # G is symmetric positive semi-definite: cond = ev_max / ev_min
    if not ev[0] > ev[-1] * 1e-10:
        return None
    w = phi * (A.T @ np.linalg.solve(G, c))
    # an ill-conditioned frame can solve with visible error: such a frame counts as degenerate
    if abs(w.sum() - 1.0) > 1e-12 or np.linalg.norm(w @ X - target) > 1e-11:
        return None
    return w


class _Near:
    """The live nodes of one grid within `radius` of one point p, nearest first (equal distances in
    row-major order, as a stable sort over the whole grid gives), and which of them p sees (the
    segment p -> node stays inside the piece; tested lazily, only for the nodes asked about)."""

    def __init__(self, grid: PieceGrid, p: np.ndarray, radius: float):
        b = grid.cell
        ny, nx = grid.shape
        f = (p @ grid.frame - grid.origin) / b  # fractional (column, row)
        r = int(math.ceil(radius / b)) + 1
        i0, i1 = max(int(math.floor(f[1])) - r, 0), min(int(math.ceil(f[1])) + r + 1, ny)
        j0, j1 = max(int(math.floor(f[0])) - r, 0), min(int(math.ceil(f[0])) + r + 1, nx)
        live = grid.mask[i0:i1, j0:j1]
        li, lj = np.nonzero(live)
        ii, jj = li + i0, lj + j0
        d = np.linalg.norm(grid.uv[ii, jj] - p, axis=1)
        keep = d <= radius
        flat = ii[keep] * nx + jj[keep]
        order = np.lexsort((flat, d[keep]))
        self.i, self.j, self.d, self.flat = ii[keep][order], jj[keep][order], d[keep][order], flat[order]
        self.grid, self.p, self.radius = grid, p, radius
        self._seen = np.full(len(self.d), -1, dtype=np.int8)

    def sees(self, ranks: np.ndarray | None = None) -> np.ndarray:
        ranks = np.arange(len(self.d)) if ranks is None else ranks
        todo = ranks[self._seen[ranks] < 0]
        if len(todo):
            self._seen[todo] = self.grid.visible(self.p, self.grid.uv[self.i[todo], self.j[todo]])
        return self._seen[ranks] == 1

    def uv(self, ranks: np.ndarray) -> np.ndarray:
        return self.grid.uv[self.i[ranks], self.j[ranks]]


def _first_seen(near: _Near) -> int | None:
    """Rank of the nearest node that near.p sees (testing the nearest few first), or None."""
    n = len(near.d)
    for lo, hi in ((0, min(4, n)), (min(4, n), n)):
        r = np.arange(lo, hi)
        s = np.nonzero(near.sees(r))[0]
        if len(s):
            return int(r[s[0]])
    return None


def _near_with(grid: PieceGrid, p: np.ndarray, radius: float, want) -> _Near:
    """The first _Near, radius doubling from `radius`, for which want(near) holds; at worst the
    whole grid (so it never loops)."""
    top = float(np.hypot(*grid.shape)) * grid.cell + float(np.linalg.norm(p - grid.uv[0, 0]))
    while True:
        near = _Near(grid, p, radius)
        if radius >= top or want(near):
            return near
        radius *= 2.0


def _ties(grid: PieceGrid, edge: np.ndarray, p: np.ndarray, radius: float = TIE_RADIUS) -> np.ndarray:
    """Flat grid indices of the ties of a point p on the outline, nearest first.

    The ties are the edge particles within 1.5 b (`radius` cells) that p SEES (the segment to them
    stays inside the piece), at most MAX_WEIGHTS. Why visibility: beside a cut (a dart narrower than a cell, a slit)
    edge particles of the other side lie within 1.5 b too; tied to them, the two legs would move as
    one rigid body and the dart could not close. Where no visible edge particle lies within 1.5 b (a
    corner or a strip thinner than the cell, the tip of a narrow dart) the ties are the nearest
    visible edge particle and those up to half a cell farther: they are the grid's representation of
    that stretch of outline, as the paper's ties are where the grid is fine enough. A point that
    sees no edge particle at all (not seen on any reasonable piece) takes the nearest ones."""
    b = grid.cell
    near = _Near(grid, p, radius * b * (1 + 1e-9))
    cand = np.nonzero(edge[near.i, near.j])[0]
    ties = cand[near.sees(cand)]
    if len(ties) == 0:
        near = _near_with(grid, p, 2 * FRAME_RADIUS * b,
                          lambda nr: bool(nr.sees(np.nonzero(edge[nr.i, nr.j])[0]).any()))
        e = np.nonzero(edge[near.i, near.j])[0]
        seen = e[near.sees(e)]
        e = seen if len(seen) else e
        ties = e[near.d[e] <= near.d[e[0]] + 0.5 * b]
    return near.flat[ties[:MAX_WEIGHTS]]


def _frame(grid: PieceGrid, p: np.ndarray, ties: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Complete a collinear (or too small) tie set to an affine frame with the nearest other visible
    particles: (flat indices, ties first; weights), or None if all particles p sees are collinear.

    2.5 b first (weighted on scale b: every ordinary case); at an acute corner, where the particles
    that close are too few or collinear, ever wider frames weighted on their own scale (with scale b,
    particles 4 b away weigh e^-16 and the system is singular); last, whatever its distance, the
    nearest visible particle off the line of the others (the part of the piece p sees is one row of
    nodes wide nearby: a narrow strip, a straight edge running into a corner)."""
    b = grid.cell
    pts = grid.uv.reshape(-1, 2)[ties]
    near = _Near(grid, p, (FALLBACK_RADIUS + 1) * b)
    first = _first_seen(near)
    if first is None:  # nothing visible that close: look farther
        near = _near_with(grid, p, 2 * (FALLBACK_RADIUS + 1) * b, lambda nr: _first_seen(nr) is not None)
        first = _first_seen(near)
    blind = first is None  # p sees no particle at all (no reasonable piece): take them as they come
    d0 = float(near.d[0] if blind else near.d[first])
    last = d0 + FALLBACK_RADIUS * b
    if last > near.radius:
        near = _Near(grid, p, last)
    others = np.nonzero((near.flat[:, None] != ties[None, :]).all(axis=1))[0]
    for radius, scale in ((FRAME_RADIUS * b, b), (d0 + FRAME_RADIUS * b, (d0 + FRAME_RADIUS * b) / 2),
                          (last, last / 2)):
        extra = others[near.d[others] <= radius]
        extra = (extra if blind else extra[near.sees(extra)])[: MAX_WEIGHTS - len(ties)]
        wt = _affine_weights(np.vstack([pts, near.uv(extra)]), p, scale)
        if wt is not None:
            return np.concatenate([ties, near.flat[extra]]), wt
    return _frame_off_line(grid, p, ties, pts)


def _frame_off_line(grid: PieceGrid, p: np.ndarray, ties: np.ndarray,
                    pts: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The last frame: the ties plus the particles reachable from them along made links (inside the
    piece, own side), nearest layers first, up to the first one off the line of the others (found
    where the part of the piece p sees is a single row of nodes, e.g. a strip one cell wide or a
    concave edge hiding the next row); weighted on the frame's own extent. None: every particle
    reachable is on one line (the piece is one row of nodes wide)."""
    b = grid.cell
    flat_uv = grid.uv.reshape(-1, 2)
    chosen = list(ties)
    base = pts[0]
    normal = None
    for u in pts[1:]:
        if np.linalg.norm(u - base) > 1e-3 * b:
            ax = (u - base) / np.linalg.norm(u - base)
            normal = np.array([-ax[1], ax[0]])
            break
    off = None
    for layer in linked_layers(grid.links, ties):
        layer = layer[np.argsort(np.linalg.norm(flat_uv[layer] - p, axis=1), kind="stable")]
        for q in layer:
            v = flat_uv[q] - base
            if normal is None:  # a single tie so far: the first other particle sets the line
                normal = np.array([-v[1], v[0]]) / np.linalg.norm(v)
                chosen.append(q)
            elif abs(v @ normal) > 1e-3 * b:
                off = q
                break
            elif len(chosen) < MAX_WEIGHTS - 1:  # keep a slot for the particle off the line
                chosen.append(q)
        if off is not None:
            break
    if off is None:
        return None
    chosen = np.array(chosen + [off], dtype=np.int64)
    X = flat_uv[chosen]
    wt = _affine_weights(X, p, float(np.linalg.norm(X - p, axis=1).max()))
    return None if wt is None else (chosen, wt)


def embed_points(grid: PieceGrid, gidx: np.ndarray, uv: np.ndarray, naive: bool, where,
                 tie_to: np.ndarray | None = None, tie_radius: float = TIE_RADIUS,
                 respread: bool = False) -> Embedding:
    """Tie points (uv, in the piece plane) to the grid of one piece; gidx maps (i, j) -> global index;
    where[n] names point n in a message. tie_to (ny, nx) bool: the nodes a point may be tied to
    (default the edge particles: outline points; engine.multilevel passes every live node to embed
    points anywhere in the piece, the fine grid's nodes in the coarse grid; embed_pattern every live
    node within HEM_RADIUS for the hem points). tie_radius: the ties' radius, cells. respread: re-tie
    the points whose weights spread over SPREAD_BOUND (bonding particles; engine/tiespread.py).

    Every point gets at least one tie (see _ties) and an exact affine frame (see _frame); the only
    refusal is a point whose visible neighbourhood is a single line of particles (the piece, where
    the point sees it, one row of nodes wide): a cell too coarse for the piece."""
    edge = grid.edge() if tie_to is None else tie_to
    k = len(uv)
    idx = np.full((k, MAX_WEIGHTS), -1, dtype=np.int64)
    w = np.zeros((k, MAX_WEIGHTS))
    nt = np.zeros(k, dtype=np.int64)
    g_flat = gidx.reshape(-1)
    flat_uv = grid.uv.reshape(-1, 2)
    # the common case for all points at once (engine/tiebatch.py, bit-identical); the rest one by one
    done, nodes, wts, nts = embed_many(grid, edge, uv, naive, Rules(tie_radius, FRAME_RADIUS, MAX_WEIGHTS,
                                                                   _affine_weights))
    idx[done] = np.where(nodes[done] >= 0, g_flat[nodes[done]], -1)
    w[done], nt[done] = wts[done], nts[done]
    for n in np.flatnonzero(~done):
        ties = _ties(grid, edge, uv[n], tie_radius)
        if naive:
            idx[n, 0], w[n, 0], nt[n] = g_flat[ties[0]], 1.0, 1
            continue
        flat, wt = ties, _affine_weights(flat_uv[ties], uv[n], grid.cell)
        if wt is None:  # collinear (or too few) ties: complete the frame
            fr = _frame(grid, uv[n], ties)
            if fr is None:
                raise SeamError(where[n], f"the particles it sees around ({uv[n][0] * 100:.2f}, {uv[n][1] * 100:.2f}) "
                                          f"cm are all on one line (the piece is one row of nodes wide there): it "
                                          f"is too thin for its cell size ({grid.cell * 100:g} cm), use a smaller cell")
            flat, wt = fr
        idx[n, : len(flat)] = g_flat[flat]
        w[n, : len(flat)] = wt
        nt[n] = len(ties)
    retied = _respread(grid, g_flat, uv, idx, w, nt) if respread and not naive else np.zeros(k, dtype=bool)
    return Embedding(idx=idx, w=w, n_ties=nt, retied=retied)


def _respread(grid: PieceGrid, g_flat: np.ndarray, uv: np.ndarray, idx: np.ndarray, w: np.ndarray,
              nt: np.ndarray) -> np.ndarray:
    """Re-tie, in place, the points whose weights spread over SPREAD_BOUND to the particles they see
    within SPREAD_REACH cells beyond the nearest, by least spread (engine/tiespread.py), where that
    lowers it; every other point keeps the paper's ties bit for bit. Returns which were re-tied."""
    b = grid.cell
    s_old = spread(w)
    out = np.zeros(len(uv), dtype=bool)
    for n in np.flatnonzero(s_old > SPREAD_BOUND):
        near = _near_with(grid, uv[n], (SPREAD_REACH + 2.0) * b, lambda nr: _first_seen(nr) is not None)
        first = _first_seen(near)
        if first is None:
            continue
        d0 = float(near.d[first])
        reach = d0 + SPREAD_REACH * max(b, d0)  # a tip d0 past the grid needs particles as deep (tiespread)
        if reach > near.radius:
            near = _Near(grid, uv[n], reach)
        r = np.flatnonzero(near.d <= reach)
        r = r[near.sees(r)]
        got = least_spread(near.uv(r), uv[n], near.d[r], b)
        if got is None or spread(got[1]) >= s_old[n]:
            continue
        t, wt = got
        idx[n], w[n] = -1, 0.0
        idx[n, :len(t)], w[n, :len(t)], nt[n], out[n] = g_flat[near.flat[r[t]]], wt, len(t), True
    return out


@dataclass
class SeamPoints:
    """Bonding particles of all seams, and outline (hem) points, of a pattern."""

    uv: np.ndarray  # (k, 2) rest position in its piece's plane
    piece: np.ndarray  # (k,) piece index
    s: np.ndarray  # (k,) arc length along its outline (file order), wrapped to [0, L)
    seam: np.ndarray  # (k,) seam index, -1 for hem points
    side: np.ndarray  # (k,) 0 = side a, 1 = side b, -1 hem
    order: np.ndarray  # (k,) n - 1 along the seam side (0 = seam start), or along the hem run
    pair_a: np.ndarray  # (P,) point index of bonding particle n on side a ...
    pair_b: np.ndarray  # ... sewn to the one on side b
    pair_seam: np.ndarray  # (P,)
    seam_ls: np.ndarray  # (S,) finished seam length l_s = min(l^I, l^II)
    seam_Rs: np.ndarray  # (S,) equilibrium spacing R_s = min(R^I, R^II)
    seam_R: np.ndarray  # (S, 2) R^I, R^II
    seam_n: np.ndarray  # (S,) N_s

    def side_points(self, s: int, side: int) -> np.ndarray:
        """Point indices of seam s's bonding particles on side `side` (0 a, 1 b), in order along the seam."""
        sel = np.nonzero((self.seam == s) & (self.side == side))[0]
        return sel[np.argsort(self.order[sel], kind="stable")]


def place_bonding(pat: PatternGeom) -> SeamPoints:
    """Bonding particles for every seam (both sides, same count) and hem points on the rest."""
    uv, piece, s_all, seam, side, order = [], [], [], [], [], []
    pa, pb, ps = [], [], []
    ls, Rs, Rr, Ns = [], [], [], []
    covered: dict[int, list[tuple[float, float]]] = {}
    k0 = 0
    for sm in pat.seams:
        A, B = sm.a, sm.b
        ba, bb = pat.pieces[A.piece].cell, pat.pieces[B.piece].cell
        n = bonding_count(A.length, B.length, ba, bb)
        Ra, Rb = bonding_spacing(A.length, B.length, ba, bb)
        for t, (sd, R) in enumerate(((A, Ra), (B, Rb))):
            ol = pat.pieces[sd.piece].outline
            s = side_arclengths(sd, n, R)
            uv.append(ol.point_at(s))
            piece.append(np.full(n, sd.piece))
            s_all.append(np.mod(s, ol.length))
            seam.append(np.full(n, sm.index))
            side.append(np.full(n, t))
            order.append(np.arange(n))
            lo = sd.s0 if sd.direction > 0 else sd.s0 - sd.length
            covered.setdefault(sd.piece, []).append((lo, lo + sd.length))
        pa.append(k0 + np.arange(n))
        pb.append(k0 + n + np.arange(n))
        ps.append(np.full(n, sm.index))
        k0 += 2 * n
        ls.append(min(A.length, B.length))
        Rs.append(min(Ra, Rb))
        Rr.append((Ra, Rb))
        Ns.append(n)
    # hem points on the parts of each outline no seam covers
    for pg in pat.pieces:
        L = pg.outline.length
        ivs = sorted(((lo % L, (lo % L) + (hi - lo)) for lo, hi in covered.get(pg.index, [])))
        if not ivs:
            runs = [(0.0, L)]
        else:
            runs = []
            for q, (lo, hi) in enumerate(ivs):
                nlo = ivs[(q + 1) % len(ivs)][0] + (L if q + 1 == len(ivs) else 0.0)
                if nlo - hi > 1e-6:
                    runs.append((hi, nlo))
        for lo, hi in runs:
            closed = not ivs
            m = max(1, math.ceil((hi - lo) / pg.cell - 1e-9))
            # interior points only when the run is bounded by seam ends (those are bonding particles)
            t = np.arange(0 if closed else 1, m)
            if len(t) == 0:
                continue
            s = lo + (hi - lo) * t / m
            uv.append(pg.outline.point_at(s))
            piece.append(np.full(len(s), pg.index))
            s_all.append(np.mod(s, L))
            seam.append(np.full(len(s), -1))
            side.append(np.full(len(s), -1))
            order.append(t)
            k0 += len(s)
    cat = lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt)  # noqa: E731
    return SeamPoints(
        uv=np.concatenate(uv) if uv else np.zeros((0, 2)), piece=cat(piece, np.int64), s=cat(s_all, np.float64),
        seam=cat(seam, np.int64), side=cat(side, np.int64), order=cat(order, np.int64),
        pair_a=cat(pa, np.int64), pair_b=cat(pb, np.int64), pair_seam=cat(ps, np.int64),
        seam_ls=np.asarray(ls, dtype=np.float64), seam_Rs=np.asarray(Rs, dtype=np.float64),
        seam_R=np.asarray(Rr, dtype=np.float64).reshape(-1, 2), seam_n=np.asarray(Ns, dtype=np.int64))


def point_names(pat: PatternGeom, pts: SeamPoints, sel: np.ndarray) -> list[str]:
    """What each embedded point is, for messages: its seam and number, or a hem point, and its piece."""
    return [f"seam {pat.seams[pts.seam[q]].name!r} bonding particle {pts.order[q] + 1} on piece "
            f"{pat.pieces[pts.piece[q]].name!r}" if pts.seam[q] >= 0 else
            f"hem point on piece {pat.pieces[pts.piece[q]].name!r}" for q in sel]


class _Names:
    """point_names, one at a time when a message needs it (not a string for every point)."""

    def __init__(self, pat: PatternGeom, pts: SeamPoints, sel: np.ndarray):
        self.pat, self.pts, self.sel = pat, pts, sel

    def __getitem__(self, n: int) -> str:
        return point_names(self.pat, self.pts, self.sel[n:n + 1])[0]


def embed_pattern(pat: PatternGeom, grids: list[PieceGrid], gidx: list[np.ndarray], naive: bool = False,
                  pts: SeamPoints | None = None, retie: bool = False) -> tuple[SeamPoints, Embedding]:
    """Bonding particles and hem points of a whole pattern (pts, or place_bonding's), tied to the
    pieces' grids (gidx[p]: grid (i, j) of piece p -> the index the embedding stores). Hem points
    are always embedded properly (they only draw the outline); bonding particles follow `naive`, and
    with `retie` the far-extrapolated ones are re-tied (engine/tiespread.py)."""
    pts = place_bonding(pat) if pts is None else pts
    k = len(pts.uv)
    emb = Embedding(idx=np.full((k, MAX_WEIGHTS), -1, np.int64), w=np.zeros((k, MAX_WEIGHTS)),
                    n_ties=np.zeros(k, np.int64), retied=np.zeros(k, dtype=bool))
    for p, grid in enumerate(grids):
        sel = np.nonzero(pts.piece == p)[0]
        if len(sel) == 0:
            continue
        for part, hem in ((sel[pts.seam[sel] >= 0], False), (sel[pts.seam[sel] < 0], True)):
            if len(part) == 0:
                continue
            # a naive seam point needs no proper embedding, a hem point does (and has its own ties)
            e = (embed_points(grid, gidx[p], pts.uv[part], False, _Names(pat, pts, part), tie_to=grid.mask,
                              tie_radius=HEM_RADIUS) if hem else
                 embed_points(grid, gidx[p], pts.uv[part], naive, _Names(pat, pts, part), respread=retie))
            emb.idx[part], emb.w[part], emb.n_ties[part], emb.retied[part] = e.idx, e.w, e.n_ties, e.retied
    return pts, emb


def build_problems(pat: PatternGeom, max_points: int | None = None) -> list[tuple[str, str]]:
    """(where, message) of everything that stops `pat` from building: each piece's grid and links,
    every bonding particle and hem point tied (no masses, no simulation), as build_model does them.
    check_pattern reports these, so a pattern that validates also builds. max_points: the most
    bonding and hem points validation ties (bounded work; garments have far fewer, see
    engine/pattern.py MAX_TIE_POINTS)."""
    return validate_build(pat, max_points)[0]


@dataclass
class Validated:
    """What validation built (validate_build): build_model reuses it for the same pieces and seams
    rather than discretising and tying them a second time (~0.1-0.3 s of every job's preparation).
    The grids carry no masses; the ties index each piece's own grid (i * nx + j)."""

    pieces: list[PieceGeom]
    seams: list
    grids: list[PieceGrid]
    pts: SeamPoints
    emb: Embedding

    def fits(self, pat: PatternGeom) -> bool:
        """True if pat's grids and ties are these: the same outlines, cells, grains and seams (what
        they depend on; a piece's placement in the world is not)."""
        same = lambda a, b: all(getattr(a, f) is getattr(b, f) or getattr(a, f) == getattr(b, f)  # noqa: E731
                                for f in ("index", "name", "outline", "polygon", "ccw", "grain", "cell"))
        return (len(pat.pieces) == len(self.pieces) and all(same(a, b) for a, b in zip(pat.pieces, self.pieces))
                and len(pat.seams) == len(self.seams) and all(a is b for a, b in zip(pat.seams, self.seams)))

    def embedding(self, gidx: list[np.ndarray]) -> Embedding:
        """The ties with each piece's grid index mapped through gidx[p] (embed_pattern's argument)."""
        idx = self.emb.idx.copy()
        for p, g in enumerate(gidx):
            sel = self.pts.piece == p
            local = self.emb.idx[sel]
            idx[sel] = np.where(local >= 0, g.reshape(-1)[np.maximum(local, 0)], -1)
        return Embedding(idx=idx, w=self.emb.w.copy(), n_ties=self.emb.n_ties.copy(), retied=self.emb.retied.copy())


def validate_build(pat: PatternGeom, max_points: int | None = None
                   ) -> tuple[list[tuple[str, str]], Validated | None]:
    """build_problems, and what it built when there are none (Validated), else None."""
    pts = place_bonding(pat)
    if max_points is not None and len(pts.uv) > max_points:
        return [("pattern", f"{len(pts.uv):,} bonding particles and hem points, over the limit of {max_points:,}: "
                             "the outlines are too long for their cells (use a larger cell size)")], None
    grids, out = [], []
    for pg in pat.pieces:
        try:
            grids.append(discretize_piece(pg, with_area=False))
        except ValueError as e:
            out.append((f"piece {pg.name!r}", str(e)))
    if out:
        return out, None
    try:
        _, emb = embed_pattern(pat, grids, [np.arange(g.mask.size).reshape(g.shape) for g in grids], pts=pts)
    except SeamError as e:
        return [(e.where, e.message)], None
    return [], Validated(pieces=list(pat.pieces), seams=list(pat.seams), grids=grids, pts=pts, emb=emb)
