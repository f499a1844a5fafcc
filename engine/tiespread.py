"""Ties of the bonding particles whose paper ties extrapolate far (engine/seams.py embed_points).

A bonding particle sits on the exact outline and the grid's particles inside it, so it is almost
always a little outside the hull of its ties and its affine weights have negative parts. On a
straight edge the paper's ties (edge particles within 1.5 b, a frame row behind them) give, for a
point delta < b beyond the edge row, weights 1 + delta/b on the row and -delta/b one row in: the
spread S = sum |w| = 1 + 2 delta/b stays below 3. At a corner of the outline beyond the last grid
nodes (a sharp tip, a waistband's end a cell past the last column) the ties lie on one side, the
point is out in two directions at once, and S reaches 4-5.7 (measured, session 13: s008's torso tip
(2.05, 1.28, -2.32), its waistband end (3.09, -0.93, -0.40, -0.76); the pencil dress (2.52, -0.50,
-1.03)). Seam forces on such a point reach its ties multiplied by up to S with opposite signs, and a
small motion of the ties throws the point far.

With Assembly.retie_corners (opt-in), where S > SPREAD_BOUND the point is re-tied. The bound is 4:
the paper's weights at a grid corner are about the product of the two edges' (1 + 2 a)(1 + 2 c) for
a point a b and c b past the last row and column, so 4 is a corner half a cell out both ways; over
that the ties are one-sided (measured: 0 points of the bundled T-shirt, skirt, trousers and tube,
and of s004, s024, s033 and the GarmentCode shirt; 10 of the dress, 61 of s008). Among the particles it
sees (the segment stays inside the piece, so only fabric on its own side of a cut or dart) within
SPREAD_REACH max(b, d0) beyond the nearest one (d0 away: a tip d0 past the grid needs particles about
as deep behind the nearest to bring S to 3), the exact affine weights (sum w = 1, sum w X = X_bond)
of least cost sum |w_t| (1 + SPREAD_COST d_t / b). That is a linear programme, whose optimum is a
basic solution: at most three particles, so it is found exactly by trying every triangle of the
candidates. A deeper particle takes the negative weight at a smaller magnitude (the signed distance
from the hull's edge is linear in the weights), which is what brings S down; SPREAD_COST prefers
the nearer of nearly equal choices. The new weights replace the old only where S falls: over the
bundled garments and the sampled corpus the re-tied points end at S <= 3.4 (from up to 5.65).

Why opt-in (session 13, 60 s CPU cap, corpus tool; before -> after): the hypothesis that these
corners keep their seams open did not hold. The re-tie does what it should to the springs: a seam
spring is capped through its ends' weights (engine/integrator.py _fit_seam_stiffness), and s019's
four waistband-corner pairs rise from 0.29-0.35 to 0.48-0.96 x the median pair stiffness. Bound 4: s008 stays capped "not closing", gap 1.11 ->
0.67 mm and 12 -> 0 crossings but length error 4.7 -> 6.0 %; s019 1.20 -> 5.8 % and 0 -> 12
crossings; the pencil dress pass -> finished (length 0.93 -> 1.02 %, crossings 2 -> 7); s002 pass
-> capped (74,048 steps in 45 s -> 98,240 in 60 s, still draping); s018 still sewing at the cap, 88
-> 99 mm open; s012 still a pass (+1.4 % steps); the dress -1.7 % steps; the others named above
bit-identical. Bound 3 (every point over the straight-edge
bound, 28 of the T-shirt): s024 gap 1.20 -> 0.50 mm, length 2.55 -> 2.15 % (still finished), s008
crossings 12 -> 92, s019 4.4 %, s018 still 80 mm open, s033 pass -> finished (11 crossings), s002,
s004, s012 still pass (s012 +49 % steps); the bundled T-shirt +19 % steps, trousers +15 %, skirt
+7 %, dress +2 %. A smooth variant (distance-weighted least norm over the 16 nearest particles in the
same reach, scale 2 b) did no better: at bound 4 s019 2.0 % and 16 crossings, s008 capped at 0.83
mm, the pencil dress pass -> capped (1.44 %, 10 crossings); at bound 3 the T-shirt +37 % steps.
"""

from __future__ import annotations

import itertools

import numpy as np

SPREAD_BOUND = 4.0  # sum |w| above which a bonding particle is re-tied (a corner half a cell out both ways)
SPREAD_REACH = 2.0  # times max(b, d0) beyond the nearest visible particle (d0 away): the candidates
SPREAD_COST = 0.1  # per cell of distance, on each unit of weight
MAX_CANDIDATES = 40  # nearest first: C(40, 3) = 9,880 triangles a point


def spread(w: np.ndarray) -> np.ndarray:
    """S = sum |w| of each row of weights (zero padded)."""
    return np.abs(w).sum(axis=-1)


def least_spread(X: np.ndarray, p: np.ndarray, d: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray] | None:
    """(rows of X, weights) of the exact affine weights of p over at most three of the candidates X
    (k, 2) at distances d (k,), of least sum |w| (1 + SPREAD_COST d / cell); None if every triangle
    is degenerate or the best one does not reproduce p to the embedding's tolerance."""
    k = min(len(X), MAX_CANDIDATES)
    if k < 3:
        return None
    T = np.array(list(itertools.combinations(range(k), 3)), dtype=np.int64)
    A = np.ones((len(T), 3, 3))
    A[:, :2, :] = X[T].transpose(0, 2, 1)
    det = np.linalg.det(A)  # twice the triangle's signed area
    ok = np.abs(det) > 1e-3 * cell * cell
    if not ok.any():
        return None
    rhs = np.broadcast_to(np.array([p[0], p[1], 1.0]), (int(ok.sum()), 3))[..., None]
    W = np.zeros((len(T), 3))
    W[ok] = np.linalg.solve(A[ok], rhs)[..., 0]
    cost = np.where(ok, (np.abs(W) * (1.0 + SPREAD_COST * d[T] / cell)).sum(axis=1), np.inf)
    best = int(np.argmin(cost))
    t, w = T[best], W[best]
    if abs(w.sum() - 1.0) > 1e-12 or np.linalg.norm(w @ X[t] - p) > 1e-11:
        return None
    return t, w
