"""A fast, exact-safe shortcut for PieceGrid.visible: segments from a point on the outline to a grid
node that certainly stay inside the piece, decided in a numba kernel without shapely.

Why: a tie or frame particle is visible from its outline point when the segment between them stays
inside the piece (engine/discretize.py PieceGrid.visible, shapely `covers` by the outline widened by
1 nm). Validation ties every bonding and hem point, ~15 segments each, and shapely costs ~4 us a
segment: the largest accepted patterns (tens of thousands of points) took seconds. Most segments
are far from every edge but the one their outline point lies on, and those are certain.

The kernel only ever answers "certainly covered" or "not sure"; a "not sure" segment goes to
shapely, so every answer of PieceGrid.visible is exactly the one shapely gives. A segment S = [p, q]
is certainly covered when
* p and q both lie within EPS_ON of one outline edge (S runs along it), or
* p lies within EPS_ON of an edge; every edge within NEAR_P of p has p at most EPS_ON outside its
  line and q strictly on its inner side (angle above SIN_MIN); and every other edge is farther
  than EPS_FAR from S, or
* every edge is farther than EPS_CLEAR (10 nm) from S: q, a grid node, is inside the widened piece,
  and points outside the piece but inside the widening are within a few nm of the outline, so q
  is inside the piece, and S, which touches no edge, with it (grid links, engine/discretize.py).
Then S leaves p into the piece and touches the outline nowhere else; within 0.1 nm of p it is inside
the 1 nm widening (see tests/test_visibility.py for the argument and a property test against
shapely). All distances are in metres; float error on coordinates below 5 m is ~1e-15 m.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

EPS_ON = 1e-13  # a point this close to an edge is on it
NEAR_P = 2e-7  # edges this close to p are judged by their side (p's neighbourhood is theirs)
EPS_FAR = 1e-11  # any other edge must stay this far from the segment
SIN_MIN = 1e-3  # q at least this far (sine of the angle) on the inner side of p's edges
EPS_CLEAR = 1e-8  # a segment this far from every edge, ending at a grid node, is inside
MAX_CELLS = 64  # a segment whose box spans more index cells is left to shapely


@njit(cache=True, nogil=True, inline="always")
def _pt_seg(px: float, py: float, ax: float, ay: float, cx: float, cy: float) -> float:
    dx, dy = cx - ax, cy - ay
    L2 = dx * dx + dy * dy
    t = 0.0 if L2 == 0.0 else ((px - ax) * dx + (py - ay) * dy) / L2
    t = min(max(t, 0.0), 1.0)
    ex, ey = ax + t * dx - px, ay + t * dy - py
    return math.sqrt(ex * ex + ey * ey)


@njit(cache=True, nogil=True, inline="always")
def _side(ox: float, oy: float, dx: float, dy: float, px: float, py: float, tol: float) -> int:
    """Sign of cross(d, p - o), 0 when p is within tol of the line (o, o + d)."""
    c = dx * (py - oy) - dy * (px - ox)
    if abs(c) <= tol * math.sqrt(dx * dx + dy * dy):
        return 0
    return 1 if c > 0 else -1


@njit(cache=True, nogil=True, inline="always")
def _seg_seg_far(px, py, qx, qy, ax, ay, cx, cy, eps: float) -> bool:
    """Whether segments pq and ac are farther apart than eps (conservative: False when unsure)."""
    s1 = _side(px, py, qx - px, qy - py, ax, ay, 1e-12)
    s2 = _side(px, py, qx - px, qy - py, cx, cy, 1e-12)
    s3 = _side(ax, ay, cx - ax, cy - ay, px, py, 1e-12)
    s4 = _side(ax, ay, cx - ax, cy - ay, qx, qy, 1e-12)
    if s1 * s2 <= 0 and s3 * s4 <= 0:
        return False  # they cross or touch (or nearly)
    d = min(_pt_seg(ax, ay, px, py, qx, qy), _pt_seg(cx, cy, px, py, qx, qy),
            _pt_seg(px, py, ax, ay, cx, cy), _pt_seg(qx, qy, ax, ay, cx, cy))
    return d > eps


@njit(cache=True, nogil=True)
def _index_keys(ring: np.ndarray, origin: np.ndarray, h: float, ncy: int, pad: float) -> tuple:
    """(cell key, edge) pairs: edge e is listed in every cell of size h that the box of one of its
    pieces (of length <= h), widened by pad, overlaps. key = column * ncy + row."""
    n = len(ring)
    cap = 16 * n + 64
    keys = np.empty(cap, np.int64)
    eids = np.empty(cap, np.int64)
    m = 0
    for e in range(n):
        ax, ay = ring[e, 0], ring[e, 1]
        cx, cy = ring[(e + 1) % n, 0], ring[(e + 1) % n, 1]
        L = math.sqrt((cx - ax) ** 2 + (cy - ay) ** 2)
        parts = max(1, int(math.ceil(L / h)))
        for k in range(parts):
            t0, t1 = k / parts, (k + 1) / parts
            x0, y0 = ax + t0 * (cx - ax), ay + t0 * (cy - ay)
            x1, y1 = ax + t1 * (cx - ax), ay + t1 * (cy - ay)
            i0 = int(math.floor((min(x0, x1) - pad - origin[0]) / h))
            i1 = int(math.floor((max(x0, x1) + pad - origin[0]) / h))
            j0 = int(math.floor((min(y0, y1) - pad - origin[1]) / h))
            j1 = int(math.floor((max(y0, y1) + pad - origin[1]) / h))
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    if m == len(keys):
                        keys = np.concatenate((keys, np.empty(len(keys), np.int64)))
                        eids = np.concatenate((eids, np.empty(len(eids), np.int64)))
                    keys[m] = i * ncy + j
                    eids[m] = e
                    m += 1
    return keys[:m], eids[:m]


@njit(cache=True, nogil=True)
def _certain(ring, sgn, keys, eids, origin, h, ncy, P, Q, out):
    """out[k] = True where segment P[k] -> Q[k] is certainly inside (module docstring)."""
    n = len(ring)
    pad = NEAR_P + EPS_FAR
    for k in range(len(P)):
        px, py, qx, qy = P[k, 0], P[k, 1], Q[k, 0], Q[k, 1]
        out[k] = False
        lq = math.sqrt((qx - px) ** 2 + (qy - py) ** 2)
        if lq < 1e-9:
            continue
        i0 = int(math.floor((min(px, qx) - pad - origin[0]) / h))
        i1 = int(math.floor((max(px, qx) + pad - origin[0]) / h))
        j0 = int(math.floor((min(py, qy) - pad - origin[1]) / h))
        j1 = int(math.floor((max(py, qy) + pad - origin[1]) / h))
        if (i1 - i0 + 1) * (j1 - j0 + 1) > MAX_CELLS:
            continue
        along, bad, near, clear, incident = False, False, False, True, False
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                key = i * ncy + j
                lo = np.searchsorted(keys, key)
                hi = np.searchsorted(keys, key, side="right")
                for r in range(lo, hi):
                    e = eids[r]
                    ax, ay = ring[e, 0], ring[e, 1]
                    cx, cy = ring[(e + 1) % n, 0], ring[(e + 1) % n, 1]
                    dp = _pt_seg(px, py, ax, ay, cx, cy)
                    if dp <= NEAR_P:
                        incident = True
                        if dp <= EPS_ON and _pt_seg(qx, qy, ax, ay, cx, cy) <= EPS_ON:
                            along = True
                            break
                        dx, dy = cx - ax, cy - ay
                        le = math.sqrt(dx * dx + dy * dy)
                        if le == 0.0:
                            bad = True
                            continue
                        near = near or dp <= EPS_ON
                        if sgn * (dx * (py - ay) - dy * (px - ax)) / le < -EPS_ON:
                            bad = True  # p outside this edge's line: a corner shapely must judge
                        elif sgn * (dx * (qy - py) - dy * (qx - px)) / (le * lq) < SIN_MIN:
                            bad = True  # q not clearly on the inner side
                    else:
                        if not _seg_seg_far(px, py, qx, qy, ax, ay, cx, cy, EPS_FAR):
                            bad = True
                        if clear and not _seg_seg_far(px, py, qx, qy, ax, ay, cx, cy, EPS_CLEAR):
                            clear = False
                if along:
                    break
            if along:
                break
        out[k] = along or (near and not bad) or (clear and not incident)


@njit(cache=True, nogil=True)
def _arc_at(ring, cum, keys, eids, origin, h, ncy, x: float, y: float) -> tuple:
    """(arc length of the outline point nearest (x, y), its distance, the next nearest edge's
    distance) over the edges indexed near (x, y); distance inf when none is."""
    n = len(ring)
    i, j = int(math.floor((x - origin[0]) / h)), int(math.floor((y - origin[1]) / h))
    best, second, arc = np.inf, np.inf, 0.0
    lo = np.searchsorted(keys, i * ncy + j)
    hi = np.searchsorted(keys, i * ncy + j, side="right")
    for r in range(lo, hi):
        e = eids[r]
        ax, ay = ring[e, 0], ring[e, 1]
        dx, dy = ring[(e + 1) % n, 0] - ax, ring[(e + 1) % n, 1] - ay
        L2 = dx * dx + dy * dy
        t = 0.0 if L2 == 0.0 else min(max(((x - ax) * dx + (y - ay) * dy) / L2, 0.0), 1.0)
        d = math.sqrt((ax + t * dx - x) ** 2 + (ay + t * dy - y) ** 2)
        a = cum[e] + t * math.sqrt(L2)
        if d < best or (d == best and a < arc):
            second = best
            best, arc = d, a
        elif d < second:
            second = d
    return arc, best, second


class OutlineIndex:
    """The outline of one piece (uv, metres) bucketed by cells of size h, for `certain`."""

    def __init__(self, ring: np.ndarray, ccw: bool, h: float):
        self.ring = np.ascontiguousarray(ring, dtype=np.float64)
        self.sgn = 1.0 if ccw else -1.0
        self.h = float(h)
        lo, hi = self.ring.min(axis=0), self.ring.max(axis=0)
        self.origin = lo - 2 * h
        self.ncy = int(math.ceil((hi[1] - self.origin[1]) / h)) + 4
        keys, eids = _index_keys(self.ring, self.origin, self.h, self.ncy, NEAR_P + 2 * EPS_FAR)
        order = np.argsort(keys, kind="stable")
        self.keys, self.eids = keys[order], eids[order]
        self._cum = None

    def arc_at(self, xy: np.ndarray) -> float | None:
        """Arc length (from the first vertex) of the outline point nearest xy, a point within
        NEAR_P of the outline, to ~1e-11 m; None when that is not sure (no edge that close, or a
        second edge as close: LinearRing.project must decide)."""
        if self._cum is None:
            seg = np.linalg.norm(np.roll(self.ring, -1, axis=0) - self.ring, axis=1)
            self._cum = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
        arc, d, d2 = _arc_at(self.ring, self._cum, self.keys, self.eids, self.origin, self.h, self.ncy,
                             float(xy[0]), float(xy[1]))
        return arc if d <= NEAR_P and d2 > d + 1e-9 else None

    def certain(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Bool per segment p[k] -> q[k] (p may be one point): True = certainly covered."""
        Q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 2)
        P = np.ascontiguousarray(np.broadcast_to(p, Q.shape), dtype=np.float64)
        out = np.zeros(len(Q), dtype=np.bool_)
        if len(Q):
            _certain(self.ring, self.sgn, self.keys, self.eids, self.origin, self.h, self.ncy, P, Q, out)
        return out


def warm_visibility() -> None:
    """Compile (or load from numba's cache) the kernels on a unit square: the validation fork
    server calls it once, so no request pays for it (server/_forkserver_warm.py)."""
    ring = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    index = OutlineIndex(ring, True, 0.25)
    index.certain(np.array([0.5, 0.0]), np.array([[0.5, 0.5]]))
    index.arc_at(np.array([0.5, 0.0]))
