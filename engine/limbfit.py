"""Closed seam rings round a limb that the limb is too big for: the seam length error they force.

Why: engine.seamrings judges the rings round the trunk (a waistband) against the trunk's girth; a
ring round an arm or a leg (a sleeve's cuff, a trouser leg's cuff) meets the same wall: it cannot
lie anywhere on a rigid limb thinner than the limb is round there. GarmentCode's s007 sews a
16.6 cm cuff (two 8.3 cm pieces) to a short sleeve that holds it on the upper arm, where
GarmentCode's mean body is 25 cm round (16.7 cm only at the wrist, 30 cm further down than the
sleeve reaches): sewing ends "equilibrium with open seams", the cuffs' side seams 63-67 mm open and
their seams to the sleeve 11-13 % long. No simulator can close it; the run says so (a `fit:` warning)
instead of leaving an open seam to be chased in the engine.

What is measured (limb_fit, for a ring engine.seamrings found sewn but not round the trunk):
1. The limb's axis: the normal of the ring's bonding midpoints (their least principal direction),
   turned (within AXIS_TILT, by AXIS_STEP, then half that round the best) to where the body's
   cross-section holding the ring's centre is least round (a tilted plane cuts a cylinder longer:
   the perpendicular cut is its least girth). The ring must enclose that section (all but
   ENCLOSE_SLACK of the section's convex hull's area inside the ring's polygon, ENCLOSE_MARGIN
   widened): an armhole's plane cuts the shoulder and the trunk, which it does not enclose.
2. The limb's girth at a distance s along that axis: the perimeter of the convex hull of the body's
   cross-section there that continues the one at the ring (the section holding the last one's
   centre, walking in LIMB_STEP steps), 0 past the limb's end (engine.ringfit.MeshSlicer).
3. How far the ring can go along the limb: the rest of the garment holds it. Each ring point on a
   piece with another seam (a sleeve's armhole seam, a trouser leg's crotch and waist seams: the
   seams leaving the ring's side pieces) is no farther along the axis from any of that seam's
   points than their distance in the flat piece (LIMB_REACH_SLACK more: the fabric stretches a
   little): the ring's reach is the mean over its points of that bound (a cuff's free side adds
   none).
4. The ring's misfit: the least of girth / length - 1 over the positions it reaches from where it
   ended, within that reach, without passing a wider part of the limb (as engine.seamrings'
   basin_min: a cuff cannot pass the elbow to the wrist, nor the hand); length: the sum of its
   seams' l_s, as round the trunk.
Diagnostic only: nothing in the run changes.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
import shapely

from .ringfit import MeshSlicer

AXIS_TILT = math.radians(20.0)  # the limb's axis is sought this far from the ring's normal
AXIS_STEP = math.radians(10.0)
LIMB_STEP = 0.01  # m between the limb's cross-sections
LIMB_MAX = 1.2  # m: the walk along a limb stops this far from the ring
ENCLOSE_MARGIN = 0.01  # m: the ring's polygon widened this much must hold the limb's section ...
ENCLOSE_SLACK = 0.2  # ... all but this share of its convex hull's area
LIMB_REACH_SLACK = 0.05  # the fabric between a ring and the seams that hold it stretches this much at most
SEARCH_RADIUS = 0.25  # m: the limb's axis is sought on the body's faces this near the ring's centre
TRACK = 0.05  # m: a limb's next cross-section holds the last one's centre, or is centred this near it


def _frame(n: np.ndarray) -> np.ndarray:
    """Rows e0, n, e1: an orthonormal frame with n its second axis."""
    h = np.eye(3)[int(np.argmin(np.abs(n)))]
    e0 = np.cross(n, h)
    e0 /= np.linalg.norm(e0)
    return np.stack([e0, n, np.cross(e0, n)])


def _tilted(n: np.ndarray, a: float, b: float) -> np.ndarray:
    """n turned by a and b about its frame's two other axes."""
    f = _frame(n)
    m = n + math.tan(a) * f[0] + math.tan(b) * f[2]
    return m / np.linalg.norm(m)


class _Slices:
    """The body's cross-sections perpendicular to an axis, each as (hull perimeter, centre, hull)."""

    def __init__(self, V: np.ndarray, F: np.ndarray, axis: np.ndarray):
        self.frame = _frame(axis)
        self.slicer = MeshSlicer(V @ self.frame.T, F)

    def at(self, s: float, near: np.ndarray) -> Optional[tuple[float, np.ndarray, shapely.Geometry]]:
        """The closed cross-section at s holding the point `near` (2,), or centred within TRACK of it."""
        best = None
        pt = shapely.Point(near)
        for p in self.slicer.sections(s):
            if len(p) < 4 or np.linalg.norm(p[0] - p[-1]) > 1e-5:
                continue
            hull = shapely.MultiPoint(p).convex_hull
            c = np.asarray(hull.centroid.coords[0])
            d = 0.0 if hull.contains(pt) else float(np.linalg.norm(c - near))
            if d <= TRACK and (best is None or d < best[0]):
                best = (d, float(hull.length), c, hull)
        return None if best is None else best[1:]


def limb_axis(V: np.ndarray, F: np.ndarray, P: np.ndarray, origin: np.ndarray) -> Optional[_Slices]:
    """The cross-sections along the limb a ring of points P (k, 3) goes round (module docstring,
    step 1), the axis pointing away from `origin` (the garment's centre: down a sleeve, to the
    hand), or None if no section at the ring is enclosed by it. The axis is sought on the faces
    within SEARCH_RADIUS of the ring's centre (a tenth of the mesh: 0.35 -> 0.1 s a ring)."""
    c = P.mean(axis=0)
    Fn = F[(np.linalg.norm(V[F] - c, axis=2) < SEARCH_RADIUS).any(axis=1)]
    n = np.linalg.svd(P - c, full_matrices=False)[2][2]
    best = None
    for step in (AXIS_STEP, AXIS_STEP / 2):
        k = int(round(AXIS_TILT / AXIS_STEP)) if best is None else 1
        base = n if best is None else best[1]
        for a in np.arange(-k, k + 1) * step:
            for b in np.arange(-k, k + 1) * step:
                m = _tilted(base, float(a), float(b))
                sl = _Slices(V, Fn, m)
                cf = c @ sl.frame.T
                got = sl.at(float(cf[1]), cf[[0, 2]])
                if got is not None and (best is None or got[0] < best[0]):
                    best = (got[0], m, sl, got[2])
    if best is None:
        return None
    m = best[1] if (c - origin) @ best[1] >= 0.0 else -best[1]
    sl = _Slices(V, F, m)
    cf = c @ sl.frame.T
    got = sl.at(float(cf[1]), cf[[0, 2]])
    if got is None:
        return None
    hull = got[2]
    ring = shapely.Polygon((P @ sl.frame.T)[:, [0, 2]]).buffer(0).buffer(ENCLOSE_MARGIN)
    if hull.difference(ring).area > ENCLOSE_SLACK * hull.area:
        return None
    return sl


def ring_reach(model, xe: np.ndarray, ring, axis: np.ndarray) -> tuple[float, float]:
    """(lo, hi): m along `axis`, the positions the ring's centre can reach as held by the seams
    leaving its side pieces (module docstring, step 3); (-inf, inf) where none holds it."""
    pts = model.pts
    lo, hi, n = 0.0, 0.0, 0
    for side_pieces in ring.pieces:
        anchors = [t for t in range(len(model.seam_names)) if t not in ring.seams
                   and len({int(p) in side_pieces for p in model.seam_pieces[t]}) == 2]
        for s in ring.seams:
            for side in (0, 1):
                if int(model.seam_pieces[s][side]) not in side_pieces:
                    continue
                r = pts.side_points(s, side)
                q = np.nonzero(np.isin(pts.seam, anchors) & (pts.piece == int(model.seam_pieces[s][side])))[0]
                if not len(q):
                    continue
                d = np.linalg.norm(pts.uv[r][:, None] - pts.uv[q][None], axis=2) * (1.0 + LIMB_REACH_SLACK)
                sq = xe[q] @ axis
                hi += float((sq[None] + d).min(axis=1).sum())
                lo += float((sq[None] - d).max(axis=1).sum())
                n += len(r)
    return (lo / n, hi / n) if n else (-np.inf, np.inf)


def limb_misfit(sl: _Slices, P: np.ndarray, length: float, reach: tuple[float, float], skin: float
                ) -> tuple[float, float, float, float]:
    """(misfit, girth there, s there, girth at the ring): the least girth / length - 1 over the
    positions (m along the axis) the ring of points P reaches from its own within `reach`, walking
    the limb's cross-sections (module docstring, steps 2 and 4: not past a wider part of the limb,
    nor its end); misfit inf if the limb has no section at the ring."""
    cf = P.mean(axis=0) @ sl.frame.T
    s0 = float(cf[1])
    got = sl.at(s0, cf[[0, 2]])
    if got is None or length <= 0.0:
        return np.inf, 0.0, s0, 0.0
    g0 = got[0] + 2.0 * math.pi * skin
    best = (g0 / length - 1.0, g0, s0)
    for d in (1, -1):
        near, s = got[1], s0 + d * LIMB_STEP
        while reach[0] <= s <= reach[1] and abs(s - s0) <= LIMB_MAX and (nxt := sl.at(s, near)) is not None:
            g, near = nxt[0] + 2.0 * math.pi * skin, nxt[1]
            if g > g0:
                break
            best = min(best, (g / length - 1.0, g, s))
            s += d * LIMB_STEP
    return (*best, g0)


def limb_fit(model, xe: np.ndarray, body, ring, P0: np.ndarray, P1: np.ndarray, skin: float, y_mid: float
             ) -> Optional[dict]:
    """engine.seamrings.RingFit's fields (but its ring) for a sewn ring (its bonding midpoints placed
    P0 and at the end P1) round a limb, or None if it encloses none; y_mid: the body's mid height
    (above it a limb is an arm)."""
    sl = limb_axis(body.vertices, body.faces, P1, xe.mean(axis=0))
    if sl is None:
        return None
    axis = sl.frame[1]
    reach = ring_reach(model, xe, ring, axis)
    f, g, s, g0 = limb_misfit(sl, P1, ring.length, reach, skin)
    if not np.isfinite(f):
        return None
    s0 = float(P1.mean(axis=0) @ axis)
    return dict(y0=float(P0[:, 1].mean()), y1=float(P1[:, 1].mean()), girth_min=g, y_min=s - s0, girth_end=g0,
                forced=f, limb="arm" if P1[:, 1].mean() > y_mid else "leg", reach=(reach[0] - s0, reach[1] - s0))
