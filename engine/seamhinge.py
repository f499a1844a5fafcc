"""Bending across closed seams (SimOptions.seam_bending; off by default): a sewn seam bends like its fabric.

Why: the grid's bending stencils (kernels._node_bending) stop at each piece's outline, so a sewn
seam is a hinge with no stiffness across it (engine/selfcontact.py, "Why the seam reach is
longer"), and self-contact excludes the pairs within 2 sqrt 2 cells across it: nothing stops a
seam folding shut into a fin whose two sides pass through each other. In GarmentCode's and CLO's
simulators the two sides of a seam become one welded mesh, and the fabric's dihedral bending runs
on across the seam line with a flat rest angle (Marvelous Designer's seam fold angle: 180 deg).

The term: per bonding pair, once it is welded (state.welded, set by kernels._pair_forces when the
pair has closed within weld_tol in the pull's linear range; before that its two points are apart
and their mean is no point of either piece), the second difference across the seam
    L = x_a - 2 x_m + x_b,   x_m = (e_I + e_II) / 2
with e_I, e_II the pair's bonding points and x_a, x_b points HINGE_REACH cells inward from them on
either piece, square to the seam line (bilinear weights over the four grid particles of the cell
they lie in: affine, so a flat sheet gives L = 0 exactly), energy k |L|^2 / 2 as a grid stencil's.
Forces -k L on x_a and x_b, +k L on each bonding point, passed to grid particles by the embedding
weights (virtual work); they sum to zero. k = B R_s / d^3, d the inward distance, R_s the seam's
pair spacing and B the fabric's bending rigidity along the stencil (the mean of the two sides'
B_weft n_weft^2 + B_warp n_warp^2): per unit area of seam strip the energy B kappa^2 / 2 of the
grid's own stencils (kb = B / b^2 at spacing b, engine/material.py). Pairs whose inward point has
no whole grid cell or sits behind a cut (a dart, a corner) get no hinge. seam_bending_open < 180:
one-sided, only the part of |L| beyond l0 = 2 d cos(open / 2) (the seam folded sharper than open).

Measured (session 16, GarmentCode's body, 60 s CPU cap, NUMBA_NUM_THREADS=1, default and option run
side by side on a host at load 9-12, so the cap stops both at similar simulated times; crossings
at the cap, default -> seam_bending = 1): s008 18 -> 12 (t 2.65 / 2.58 s), s038 14 -> 7 (1.96 /
1.92), s020 11 -> 7 (1.86 / 1.82), s037 10 -> 10, but s010 16 -> 34 (2.11 / 2.10; its sew "not
closing", gap 1.75 mm), s006 39 -> 66 (3.54 / 3.28) and s027 32 -> 133 (both at 1.70 s, 39,296
steps, on a quieter host); s011 113 -> 99 (2.17 s). At 4x: s037 10, s008 26. Passes kept: s004
(48,192 -> 52,288 steps), s033 (41,600 -> 87,936), s012 (52,160 -> 89,920), GarmentCode's hoody
(32,896 -> 36,096). Bundled garments (steps, all
converge, 0 crossings): T-shirt 4,992 -> 5,056, tube 21,056 -> 23,488, skirt 36,672 -> 43,840,
dress 39,104 -> 42,496, trousers 41,280 -> 36,224. One-sided at seam_bending_open = 90: s033 45,312
steps but 6 crossings (pass lost), s010 44 crossings at 2.54 s, skirt 40,320, T-shirt 5,120. So
opt-in: fewer crossings on four of seven fin/godet designs, more on two, and slower settling (a
flat rest fights the seams a garment holds bent: s033 and s012 take 1.7-2.1x the steps).

seam_bending_rest (round 2): "weld" / "weld_fold" take each hinge's rest from the fold it had when
its pair welded: l0 = |L| at that step (kernels.seam_forces welds the pair earlier in the same step;
State.hinge_rest keeps it per pair, -1 until then, so a back-off restores it with the welds), the
larger of it and seam_bending_open's; "weld" k (|L| - l0)^2 / 2 both ways, "weld_fold" only beyond
l0 (the seam folding sharper than it was sewn: a fin closing). |L| and not the vector L0: a stored
world vector would push back on a seam that only turns with the garment. Measured (1x, 60 s CPU
cap, default and weld_fold side by side at load 6-10, crossings default -> weld_fold, round 1's
flat in brackets): s027 23 -> 95 (t 2.03 / 1.74 s) [133], s010 15 -> 33 (2.96 / 2.80 s) [34], s006
68 -> 62 (4.14 / 3.99 s) [66], s038 14 -> 70 (2.69 / 2.49 s) [7], s008 8 -> 6 (3.67 / 3.48 s)
[12], s020 13 -> 9 (2.66 / 2.60 s) [7]. Passes kept, steps: s033 53,760
(default 41,600) [87,936], s012 56,960 (52,160) [89,920]; bundled T-shirt 4,992 (= default), skirt
37,440 (36,672) [43,840], dress 41,472 (39,104) [42,496], all 0 crossings. So it settles nearly like
the default, but crossings: fewer on s006, s008, s020, no fewer than flat's on s027 and s010, and
5x on s038 (where flat helped): not a fix; opt-in. "weld" (two-sided) is built and tested, not measured.
Where s027's crossings form at 1x flat (tools/crossing_trace.py, 50 s cap, t = 1.61 s: 132): 790
already at t = 0.2 s while sewing, 104-337 through the sew, 161 at the drape's start; 110 of the
132 are the front waistband x the front torso, most between particles the self-contact does NOT
exclude, 5.6-15 mm from the seam (the torso's edge strip through the waistband beside their seam;
the default's were fins between excluded pairs, session 14).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from numba import njit

from .kernels import _scatter

HINGE_REACH = 1.0  # cells inward from the seam line to each side's stencil point
# SimOptions.seam_bending_rest: 0 flat (rest |L| = 0, or l0 of seam_bending_open); 1 weld: energy
# k (|L| - l0)^2 / 2 both ways, l0 = |L| when the pair welded (or the open angle's, the larger);
# 2 weld_fold: the same, only where |L| > l0 (folded sharper than at the weld)
REST_MODES = {"flat": 0, "weld": 1, "weld_fold": 2}


@dataclass(frozen=True)
class SeamHinges:
    """The hinges of a model, at the fabric's own stiffness (scale 1)."""

    pair: np.ndarray  # (Q,) bonding pair index
    idx: np.ndarray  # (2Q, 4) atlas particle indices of the inward points: row 2q side I, 2q + 1 side II
    w: np.ndarray  # (2Q, 4) bilinear weights
    k: np.ndarray  # (Q,) N/m
    d: np.ndarray  # (Q,) m: the inward distance on each side

    def scaled(self, scale: float, open_deg: float = 180.0, rest: str = "flat", n_pairs: int = 0) -> tuple:
        """(pair, idx, w, k * scale, l0, rest, mode): the step's hinge group. open_deg < 180: the hinge
        acts only where the seam has folded to a sharper angle than this (|L| > l0 = 2 d cos(open_deg / 2)).
        rest (REST_MODES): "weld" / "weld_fold" measure from |L| at the weld instead, kept per pair
        in the group's rest (n_pairs,) (the Integrator copies it from and to State.hinge_rest)."""
        l0 = 2.0 * self.d * np.cos(np.radians(open_deg) / 2.0) if open_deg < 180.0 else np.zeros(len(self.d))
        mode = REST_MODES[rest]
        return (self.pair, self.idx, self.w, self.k * float(scale), l0, np.full(n_pairs if mode else 0, -1.0), mode)


def empty_group() -> tuple:
    """A hinge group with no hinges (the option off): the step walks nothing."""
    return (np.zeros(0, np.int64), np.zeros((0, 4), np.int64), np.zeros((0, 4)), np.zeros(0), np.zeros(0),
            np.zeros(0), 0)


def _normals(p: np.ndarray) -> np.ndarray:
    """Unit normals (m, 2) to the polyline p (m >= 2 points; central differences, one-sided at the ends)."""
    t = np.zeros_like(p)
    t[1:-1] = p[2:] - p[:-2]
    t[0], t[-1] = p[1] - p[0], p[-1] - p[-2]
    n = np.stack([-t[:, 1], t[:, 0]], axis=1)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(ln > 0, n / np.where(ln > 0, ln, 1.0), 0.0)


def _embed_inward(model, piece: int, P: np.ndarray, nrm: np.ndarray, d: np.ndarray):
    """For points P (m, 2) on piece's outline with unit normals nrm: (ok, idx (m, 4), w (m, 4), n_in (m, 2)),
    the point d inward embedded bilinearly in its grid cell (all four nodes live and visible)."""
    info = model.pieces[piece]
    g = info.grid
    ny, nx = g.shape
    m = len(P)
    inside_p = shapely.contains_xy(g.inside, *(P + 0.3 * d[:, None] * nrm).T)
    inside_m = shapely.contains_xy(g.inside, *(P - 0.3 * d[:, None] * nrm).T)
    sign = np.where(inside_p & ~inside_m, 1.0, np.where(inside_m & ~inside_p, -1.0, 0.0))
    n_in = nrm * sign[:, None]
    Q = P + d[:, None] * n_in
    f = (Q @ g.frame - g.origin) / g.cell
    j0, i0 = np.floor(f[:, 0]).astype(np.int64), np.floor(f[:, 1]).astype(np.int64)
    fx, fy = f[:, 0] - j0, f[:, 1] - i0
    ok = (sign != 0) & (i0 >= 0) & (i0 + 1 < ny) & (j0 >= 0) & (j0 + 1 < nx)
    i0c, j0c = np.clip(i0, 0, ny - 2), np.clip(j0, 0, nx - 2)
    ii = np.stack([i0c, i0c, i0c + 1, i0c + 1], axis=1)
    jj = np.stack([j0c, j0c + 1, j0c, j0c + 1], axis=1)
    w = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], axis=1)
    ok &= g.mask[ii, jj].all(axis=1)
    node_uv = g.uv[ii, jj]  # (m, 4, 2)
    ok &= np.linalg.norm((w[:, :, None] * node_uv).sum(axis=1) - Q, axis=1) <= 1e-9 + 1e-6 * g.cell
    rows = np.flatnonzero(ok)
    if len(rows):
        ok[rows] &= g.visible(P[rows], Q[rows])
        for c in range(4):
            rows = np.flatnonzero(ok)
            ok[rows] &= g.visible(Q[rows], node_uv[rows, c])
    idx = ii * model.W + info.col0 + jj
    return ok, idx, w, n_in @ g.frame


def build_hinges(model) -> SeamHinges:
    """Every bonding pair's hinge whose two inward points embed (SeamHinges), in pair order."""
    pts = model.pts
    P = len(pts.pair_a)
    K = len(pts.uv)
    nrm = np.zeros((K, 2))
    for s in range(len(model.seam_names)):
        for side in (0, 1):
            sel = pts.side_points(s, side)
            if len(sel) >= 2:
                nrm[sel] = _normals(pts.uv[sel])
    cell = np.array([p.grid.cell for p in model.pieces])
    ends = (pts.pair_a, pts.pair_b)
    d = HINGE_REACH * np.maximum(cell[pts.piece[pts.pair_a]], cell[pts.piece[pts.pair_b]]) if P else np.zeros(0)
    ok = np.ones(P, bool)
    idx = np.zeros((P, 2, 4), np.int64)
    w = np.zeros((P, 2, 4))
    B = np.zeros((P, 2))
    for t, e in enumerate(ends):
        for piece in np.unique(pts.piece[e]) if P else []:
            rows = np.flatnonzero(pts.piece[e] == piece)
            okp, ip, wp, ng = _embed_inward(model, int(piece), pts.uv[e[rows]], nrm[e[rows]], d[rows])
            lat, b = model.pieces[piece].lattice, model.pieces[piece].grid.cell
            ok[rows] &= okp
            idx[rows, t], w[rows, t] = ip, wp
            B[rows, t] = (lat.kb_weft * ng[:, 0] ** 2 + lat.kb_warp * ng[:, 1] ** 2) * b * b
    q = np.flatnonzero(ok)
    k = B[q].mean(axis=1) * pts.seam_Rs[pts.pair_seam[q]] / d[q] ** 3 if len(q) else np.zeros(0)
    return SeamHinges(pair=q.astype(np.int64), idx=np.ascontiguousarray(idx[q].reshape(-1, 4)),
                      w=np.ascontiguousarray(w[q].reshape(-1, 4)), k=np.asarray(k, np.float64),
                      d=np.asarray(d[q], np.float64))


def stencil(hinges: tuple, emb_idx: np.ndarray, emb_w: np.ndarray, pair_a: np.ndarray, pair_b: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The hinges' stencils as a sparse matrix C (hinge x particle): (rows, cols, vals, k), so that
    L = C x per component and K = C^T diag(k) C (engine/stepbound.py, integrator.stiffness_bound)."""
    h_pair, h_idx, h_w, h_k = hinges[:4]
    Q = len(h_pair)
    rows, cols, vals = [], [], []
    parts = [(h_idx[0::2], h_w[0::2], 1.0), (h_idx[1::2], h_w[1::2], 1.0),
             (emb_idx[pair_a[h_pair]], emb_w[pair_a[h_pair]], -1.0), (emb_idx[pair_b[h_pair]], emb_w[pair_b[h_pair]], -1.0)]
    for i, wt, sign in parts:
        okc = i >= 0
        rows.append(np.arange(Q)[:, None].repeat(i.shape[1], axis=1)[okc])
        cols.append(i[okc])
        vals.append(sign * wt[okc])
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), np.asarray(h_k, np.float64)


@njit(cache=True, nogil=True, inline="always")
def _point(x, idx, w, r):
    px = py = pz = 0.0
    for t in range(4):
        q = idx[r, t]
        px += w[r, t] * x[q, 0]
        py += w[r, t] * x[q, 1]
        pz += w[r, t] * x[q, 2]
    return px, py, pz


@njit(cache=True, nogil=True, inline="always")
def _spread(f, idx, w, r, fx, fy, fz):
    for t in range(4):
        q = idx[r, t]
        f[q, 0] += w[r, t] * fx
        f[q, 1] += w[r, t] * fy
        f[q, 2] += w[r, t] * fz


@njit(cache=True, nogil=True)
def hinge_forces(x, f, xe, emb_idx, emb_w, pair_a, pair_b, welded, h_pair, h_idx, h_w, h_k, h_l0, h_rest, mode):
    """Add the welded pairs' hinge forces to f (N, 3); xe holds the bonding points' positions this
    step (kernels.seam_forces placed them). mode 0 (flat): h_l0 > 0: energy k (|L| - l0)^2 / 2 beyond
    |L| = l0 only (SimOptions.seam_bending_open), else k |L|^2 / 2. mode 1, 2 (REST_MODES): l0 is
    the larger of h_l0 and h_rest[p], |L| the step the pair was first seen welded (recorded here:
    the pair welds in kernels.seam_forces earlier in the same step); mode 1 both ways, mode 2 only
    beyond l0. Returns the hinges' energy."""
    energy = 0.0
    for q in range(h_pair.shape[0]):
        p = h_pair[q]
        if welded[p] == 0:
            continue
        a, b = pair_a[p], pair_b[p]
        ax, ay, az = _point(x, h_idx, h_w, 2 * q)
        bx, by, bz = _point(x, h_idx, h_w, 2 * q + 1)
        lx = ax + bx - xe[a, 0] - xe[b, 0]
        ly = ay + by - xe[a, 1] - xe[b, 1]
        lz = az + bz - xe[a, 2] - xe[b, 2]
        k = h_k[q]
        l0 = h_l0[q]
        if mode > 0 or l0 > 0.0:  # measured from a rest length l0 (the weld's, or the open angle's)
            ln = math.sqrt(lx * lx + ly * ly + lz * lz)
            if mode > 0:
                if h_rest[p] < 0.0:
                    h_rest[p] = ln
                l0 = max(l0, h_rest[p])
                if ln <= 1e-12 or (mode == 2 and ln <= l0):
                    continue
            elif ln <= l0:  # one-sided: only the part of |L| beyond l0
                continue
            energy += 0.5 * k * (ln - l0) * (ln - l0)
            k *= (ln - l0) / ln
        else:
            energy += 0.5 * k * (lx * lx + ly * ly + lz * lz)
        fx, fy, fz = k * lx, k * ly, k * lz
        _spread(f, h_idx, h_w, 2 * q, -fx, -fy, -fz)
        _spread(f, h_idx, h_w, 2 * q + 1, -fx, -fy, -fz)
        _scatter(f, emb_idx, emb_w, a, fx, fy, fz)
        _scatter(f, emb_idx, emb_w, b, fx, fy, fz)
    return energy
