"""engine.visibility: the kernel's "certainly inside" must imply shapely's answer, always.

Why it holds (engine/visibility.py): let S = [p, q] with p on an edge. Every edge within NEAR_P = 2 r
of p has p at most EPS_ON outside its line and q at sine >= SIN_MIN inside it, so S(t) is strictly on
the inner side of each of them for t > EPS_ON / SIN_MIN = 0.1 nm. For such t <= r the nearest outline
point y of S(t) is within 2 r of p, on one of those edges (or their shared vertex), and the open
segment S(t) -> y meets no outline: S(t) is inside. Beyond r the segment touches no edge (those near
p: it is strictly inside their lines; the others: farther than EPS_FAR), so it stays inside. The
first 0.1 nm are within the 1 nm widening. A segment along one edge (both ends within EPS_ON of it)
lies within EPS_ON of the piece. A segment farther than EPS_CLEAR from every edge that ends at a
grid node (inside the widened piece, so inside the piece: the widening is a few nm) is inside.
So "certain" -> covered; the tests check it against shapely on
random, concave, grid-aligned and slit outlines, and that the shortcut decides most segments.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.visibility import OutlineIndex


def _star(rng: np.random.Generator, n: int) -> np.ndarray:
    t = np.sort(rng.uniform(0, 2 * math.pi, n))
    r = rng.uniform(0.05, 0.3, n)
    return np.c_[r * np.cos(t), r * np.sin(t)]


def _comb(teeth: int, gap: float) -> np.ndarray:
    """A comb: slits `gap` wide between teeth, all edges grid-aligned (cell 0.01)."""
    pts = [(0.0, 0.0)]
    x = 0.0
    for _ in range(teeth):
        pts += [(x + 0.03, 0.0), (x + 0.03, 0.08), (x + 0.03 + gap, 0.08), (x + 0.03 + gap, 0.0)]
        x += 0.03 + gap
    pts += [(x + 0.03, 0.0), (x + 0.03, 0.12), (0.0, 0.12)]
    return np.array(pts)


def _check(ring: np.ndarray, cell: float, rng: np.random.Generator, n: int = 400) -> float:
    """Random outline points p (on edges and at vertices) to nodes q near them; returns the share
    the kernel decided, after checking every decided one against shapely."""
    poly = shapely.Polygon(ring)
    assert poly.is_valid
    inside = poly.buffer(1e-9, join_style="mitre")
    idx = OutlineIndex(ring, shapely.is_ccw(shapely.LinearRing(ring)), cell)
    seg = np.roll(ring, -1, axis=0) - ring
    e = rng.integers(0, len(ring), n)
    t = np.where(rng.random(n) < 0.2, 0.0, rng.random(n))
    P = ring[e] + t[:, None] * seg[e]
    # grid nodes around p (so some lie exactly on grid-aligned edges), and random points
    Q = np.where(rng.random((n, 1)) < 0.5, np.round((P + rng.normal(0, 1.5 * cell, (n, 2))) / cell) * cell,
                 P + rng.normal(0, 1.5 * cell, (n, 2)))
    live = shapely.intersects_xy(inside, Q[:, 0], Q[:, 1])
    P, Q = P[live], Q[live]
    sure = idx.certain(P, Q)
    coords = np.empty((2 * len(P), 2))
    coords[0::2], coords[1::2] = P, Q
    covered = shapely.covers(inside, shapely.linestrings(coords, indices=np.repeat(np.arange(len(P)), 2)))
    wrong = np.flatnonzero(sure & ~covered)
    assert len(wrong) == 0, (P[wrong[:3]], Q[wrong[:3]])
    # grid links: both ends nodes (inside the widened piece), neither necessarily on the outline
    A = Q[:-1]
    B = np.where(rng.random((len(A), 1)) < 0.5, Q[1:], A + rng.normal(0, cell, A.shape))
    live = shapely.intersects_xy(inside, B[:, 0], B[:, 1])
    A, B = A[live], B[live]
    coords = np.empty((2 * len(A), 2))
    coords[0::2], coords[1::2] = A, B
    cov2 = shapely.covers(inside, shapely.linestrings(coords, indices=np.repeat(np.arange(len(A)), 2)))
    sure2 = idx.certain(A, B)
    assert not (sure2 & ~cov2).any()
    return sure.sum() / max(1, covered.sum())


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31), st.integers(3, 200), st.sampled_from([0.005, 0.01, 0.03]))
def test_certain_implies_covered_on_random_outlines(seed, n, cell):
    rng = np.random.default_rng(seed)
    ring = _star(rng, n)
    if not shapely.Polygon(ring).is_valid:
        return
    _check(ring, cell, rng)
    _check(ring[::-1].copy(), cell, rng)  # clockwise too


def test_certain_implies_covered_on_combs_and_rectangles():
    rng = np.random.default_rng(1)
    for ring in (_comb(6, 0.001), _comb(4, 0.02), np.array([[0, 0], [0.4, 0], [0.4, 0.04], [0, 0.04]])):
        share = _check(ring, 0.01, rng, 2000)
        share_cw = _check(ring[::-1].copy(), 0.01, rng, 2000)
        assert share > 0.6 and share_cw > 0.6  # the shortcut decides most covered segments


def test_a_segment_across_a_slit_is_never_certain():
    ring = _comb(1, 1e-4)  # one slit 0.1 mm wide, from y = 0 to 0.08, at x = 0.03
    idx = OutlineIndex(ring, shapely.is_ccw(shapely.LinearRing(ring)), 0.01)
    p = np.array([[0.03, 0.04], [0.03, 0.04]])
    q = np.array([[0.04, 0.04], [0.02, 0.05]])  # across the slit, and back along its own side
    assert list(idx.certain(p, q)) == [False, True]
