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

Ties: each bonding particle is tied rigidly to the edge particles of its piece within 1.5 b^p.
"Rigid" is implemented as an embedding: the bonding particle is an affine combination
x_bond = sum_t w_t x_t of its tied particles, with weights that reproduce its rest position
exactly (sum w_t = 1, sum w_t X_t = X_bond, distance-weighted least norm). It has no degrees of
freedom of its own; forces on it are passed to its ties by the same weights (virtual work), so the
piece keeps its size and the bonding particle stays where the outline is. When the ties are
collinear (a straight, grid-aligned edge) the affine frame is completed with the nearest other
particles (within 2.5 b) -- they are "frame" particles, not ties. At an acute corner there may be
no edge particle within 1.5 b at all, or the ties and the particles within 2.5 b may all be
collinear; then the frame is searched up to 4 b beyond the nearest particle (weighted on that
scale). A BONDING particle must still have at least one tie (the paper's rule): if it has none the
build fails loudly, naming the seam and point (use a smaller cell); hem points, which carry no
force, may use the wider frame alone.

Naive joining (the paper's baseline): each bonding particle is replaced by its nearest grid edge
particle (weight 1): the seam then follows the grid's staircase, not the outline.

Outline (hem) points: the non-seam parts of every outline get points at spacing <= b, embedded the
same way; they carry no force and serve the exported mesh (boundary band) and the outline metric.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .discretize import PieceGrid
from .pattern import PatternGeom, SideGeom

TIE_RADIUS = 1.5  # in cells (docs/METHOD.md section 3)
FRAME_RADIUS = 2.5  # in cells, only to complete a collinear tie set
FALLBACK_RADIUS = 4.0  # in cells beyond the nearest particle: frame search at acute corners
MAX_WEIGHTS = 16


class SeamError(ValueError):
    pass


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


def _affine_weights(X: np.ndarray, target: np.ndarray, scale: float) -> np.ndarray | None:
    """Distance-weighted least-norm affine weights w: sum w = 1, sum w X = target; None if degenerate."""
    d2 = ((X - target) ** 2).sum(axis=1) / (scale * scale)
    phi = np.exp(-d2)
    A = np.vstack([X.T - target[:, None], np.ones(len(X))])  # 3 x k; rows: x, y offsets, 1
    c = np.array([0.0, 0.0, 1.0])
    G = (A * phi) @ A.T
    if len(X) < 3 or np.linalg.cond(G) > 1e10:
        return None
    w = phi * (A.T @ np.linalg.solve(G, c))
    # an ill-conditioned frame can solve with visible error: such a frame counts as degenerate
    if abs(w.sum() - 1.0) > 1e-12 or np.linalg.norm(w @ X - target) > 1e-11:
        return None
    return w


def embed_points(grid: PieceGrid, gidx: np.ndarray, uv: np.ndarray, naive: bool, where: list[str],
                 require_tie: np.ndarray | None = None) -> Embedding:
    """Tie points (uv, in the piece plane) to the grid of one piece; gidx maps (i, j) -> global index."""
    b = grid.cell
    edge = grid.edge()
    ei, ej = np.nonzero(edge)
    euv = grid.uv[ei, ej]
    ii, ij = np.nonzero(grid.mask)
    iuv = grid.uv[ii, ij]
    k = len(uv)
    idx = np.full((k, MAX_WEIGHTS), -1, dtype=np.int64)
    w = np.zeros((k, MAX_WEIGHTS))
    nt = np.zeros(k, dtype=np.int64)
    for n in range(k):
        d = np.linalg.norm(euv - uv[n], axis=1)
        if naive:
            t = int(np.argmin(d))
            idx[n, 0], w[n, 0], nt[n] = gidx[ei[t], ej[t]], 1.0, 1
            continue
        ties = np.nonzero(d <= TIE_RADIUS * b * (1 + 1e-9))[0]
        if len(ties) == 0 and require_tie is not None and require_tie[n]:
            raise SeamError(f"{where[n]}: no edge particle within 1.5 cells ({TIE_RADIUS * b * 100:.2f} cm) of the "
                            f"bonding particle at ({uv[n][0] * 100:.2f}, {uv[n][1] * 100:.2f}) cm (an acute corner "
                            f"or a part thinner than the cell): use a smaller cell size or blunt the corner")
        ties = ties[np.argsort(d[ties], kind="stable")][:MAX_WEIGHTS]
        pts = euv[ties]
        gi = list(gidx[ei[ties], ej[ties]])
        wt = _affine_weights(pts, uv[n], b)
        if wt is None:  # collinear (or too few) ties: complete the frame with the nearest other particles
            di = np.linalg.norm(iuv - uv[n], axis=1)
            # 2.5 b first (scale b: the weighting of every ordinary case); at an acute corner, where
            # the particles that close are too few or collinear, ever wider frames weighted on their
            # own scale (with scale b, particles 4 b away weigh e^-16 and the system is singular)
            d0 = float(di.min())
            for radius, scale in ((FRAME_RADIUS * b, b), (d0 + FRAME_RADIUS * b, (d0 + FRAME_RADIUS * b) / 2),
                                  (d0 + FALLBACK_RADIUS * b, (d0 + FALLBACK_RADIUS * b) / 2)):
                near = np.nonzero(di <= radius)[0]  # only these few, not every particle, in Python
                extra = [q for q in near[np.argsort(di[near], kind="stable")]
                         if gidx[ii[q], ij[q]] not in gi][: MAX_WEIGHTS - len(gi)]
                wt = _affine_weights(np.vstack([pts, iuv[extra]]), uv[n], scale)
                if wt is not None:
                    break
            if wt is None:
                if len(ties) == 0:
                    raise SeamError(f"{where[n]}: no edge particle within 1.5 cells ({TIE_RADIUS * b * 100:.2f} cm) "
                                    f"of the bonding particle at ({uv[n][0] * 100:.2f}, {uv[n][1] * 100:.2f}) cm "
                                    f"and the particles near it are collinear: the piece is too thin for its "
                                    f"cell size")
                raise SeamError(f"{where[n]}: its ties are collinear and no particle within {FALLBACK_RADIUS:g} "
                                f"cells of the nearest completes the frame: the piece is too thin for its cell size")
            pts = np.vstack([pts, iuv[extra]])
            gi += list(gidx[ii[extra], ij[extra]])
        idx[n, : len(gi)] = gi
        w[n, : len(gi)] = wt
        nt[n] = len(ties)
    return Embedding(idx=idx, w=w, n_ties=nt)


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
