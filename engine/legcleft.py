"""Where a body's thighs nearly touch: the seams held open there are named (no run can close them).

Why: a trouser's inner leg walls run down both thighs from the crotch, and between the thighs lie
two layers of fabric, each kept `skin` off its thigh (the body contact) and the contact radius r
from the other (engine.selfcontact). Where the thighs are closer than 2 skin + r the two layers
cannot both lie between them: the crotch junction cannot reach the crotch, and a seam (an inseam, a
crotch seam) whose sides must meet there stays open, whatever the pulls or the time. GarmentCode's
mean_all body (legs together; GarmentCode's own sampler sews trousers on a legs-apart pose): one
trunk section down to y 0.775 m, below it the thighs 6.7 mm apart at 0.76, 10.0 at 0.74, 15.4 at
0.72, 21.8 at 0.70, 36.9 at 0.66, 55.5 at 0.60 m; at 1 cm cells (r 8.5 mm) and the 4 mm skin the
cleft is the 6 cm below the crotch. The pattern is not wrong, the pose is: the run says so.

What (leg_cleft): the body's horizontal sections every LEVEL_STEP, down from the lowest level where
the trunk near its axis is one section (the crotch); at each level, the distance between the
sections left and right of the axis; the cleft is the heights from the crotch down to the last
level closer than 2 skin + r, and the strip between the legs there (its middle x, its depth in z).
cleft_warnings: at the end of a run, a seam with open pairs wider than HELD_OPEN_GAP whose two sides
both lie in (or within CLEFT_MARGIN of) that strip is named, with the zone. Diagnostic only. Both
sides, not the pair's midpoint: a dress capped while sewing has front and back skirt points 25 cm
apart whose midpoint lies between the legs (GarmentCode's s015: 4 seams named by the midpoint rule).
And only once sewing has ended (engine.simulate): a seam still closing at a cap is not held open
(s015 capped while sewing at 0.67 s still had 1 seam with both sides in the strip).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import shapely

from .heldopen import HELD_OPEN_GAP
from .ringfit import TRUNK_REACH, BodyGirth, _centre

LEVEL_STEP = 0.005  # m between the sections
SECTION_AREA_MIN = 1e-4  # m^2: smaller sections (a fingertip, a mesh sliver) are not a leg
CLEFT_MARGIN = 0.03  # m: an open pair this near the cleft's strip counts as in it (its sides lie on the thighs)
SCAN_FROM = 0.6  # the scan for the crotch starts this fraction of the body's height up (below the hands' tops)
SCAN_TO = 0.25  # ... and ends here (the knees)


@dataclass
class Cleft:
    """The strip between the thighs where two layers of fabric do not fit (module docstring)."""

    y_lo: float  # m: lowest level where the thighs are closer than `need`
    y_hi: float  # m: the crotch (the lowest level with one trunk section)
    x: float  # m: the strip's middle (between the thighs' inner sides)
    z_lo: float  # m: the strip's depth, front to back (where both thighs reach)
    z_hi: float
    need: float  # m: 2 skin + r
    gaps: list[tuple[float, float]]  # (y, gap m) for each level from the crotch down to y_lo


def _legs(secs: list[np.ndarray], axis: np.ndarray) -> tuple[list, list]:
    """The sections near the trunk's axis (TRUNK_REACH) left and right of it, as polygons."""
    left, right = [], []
    for p in secs:
        if len(p) < 4:
            continue
        c = _centre(p)
        if np.linalg.norm(c - axis) > TRUNK_REACH:
            continue
        g = shapely.Polygon(p).buffer(0)
        if g.area < SECTION_AREA_MIN:
            continue
        (left if c[0] < axis[0] else right).append(g)
    return left, right


def leg_cleft(vertices: np.ndarray, faces: np.ndarray, skin: float, radius: float) -> Optional[Cleft]:
    """The cleft between the thighs of a body (module docstring), or None where the legs are apart
    (already 2 skin + radius apart just below the crotch) or no crotch is found."""
    bg = BodyGirth(vertices, faces)
    need = 2.0 * skin + radius
    H = bg.yhi - bg.ylo
    crotch, gaps, strip = None, [], None
    for y in np.arange(bg.ylo + SCAN_FROM * H, bg.ylo + SCAN_TO * H, -LEVEL_STEP):
        left, right = _legs(bg.sections(float(y)), bg.axis)
        if not (left and right):
            if crotch is None:
                continue
            break
        crotch = float(y) + LEVEL_STEP if crotch is None else crotch
        L, R = shapely.unary_union(left), shapely.unary_union(right)
        gap = float(shapely.distance(L, R))
        if gap >= need:
            break
        gaps.append((float(y), gap))
        if strip is None:  # the strip's middle and depth, from the first level (the narrowest)
            x = 0.5 * (L.bounds[2] + R.bounds[0])
            strip = (x, max(L.bounds[1], R.bounds[1]), min(L.bounds[3], R.bounds[3]))
    if crotch is None or not gaps:
        return None
    return Cleft(y_lo=gaps[-1][0], y_hi=crotch, x=strip[0], z_lo=strip[1], z_hi=strip[2], need=need, gaps=gaps)


def in_cleft(p: np.ndarray, c: Cleft, margin: float = CLEFT_MARGIN) -> np.ndarray:
    """(n,) bool: the points p (n, 3) in the cleft's strip, or within `margin` of it."""
    half = max(g for _, g in c.gaps) / 2.0 + margin
    return ((p[:, 1] >= c.y_lo - margin) & (p[:, 1] <= c.y_hi + margin) & (np.abs(p[:, 0] - c.x) <= half)
            & (p[:, 2] >= c.z_lo - margin) & (p[:, 2] <= c.z_hi + margin))


def cleft_seams(xa: np.ndarray, xb: np.ndarray, open_: np.ndarray, pair_seam: np.ndarray, n_seams: int, c: Cleft,
                min_gap: float = HELD_OPEN_GAP) -> tuple[np.ndarray, np.ndarray]:
    """Per seam (n_seams,): how many of its open pairs (open_ (P,) bool, sides xa, xb (P, 3) farther
    apart than min_gap) have both sides in the cleft, and the widest of them (m)."""
    gap = np.linalg.norm(xa - xb, axis=1)
    sel = open_ & (gap > min_gap) & in_cleft(xa, c) & in_cleft(xb, c)
    count = np.bincount(pair_seam[sel], minlength=n_seams)
    widest = np.zeros(n_seams)
    np.maximum.at(widest, pair_seam[sel], gap[sel])
    return count, widest


def cleft_warnings(names: list[str], count: np.ndarray, widest: np.ndarray, c: Cleft, skin: float,
                   radius: float) -> list[str]:
    """One sentence per seam with open pairs in the cleft (cleft_seams)."""
    out = []
    for n, k, w in zip(names, count, widest):
        if k == 0:
            continue
        out.append(f"legs: seam '{n}' is held open between the thighs: {int(k)} pair{'s' if k > 1 else ''} up to "
                   f"{1e3 * w:.0f} mm apart where the body's thighs are {1e3 * min(g for _, g in c.gaps):.0f}-{1e3 * max(g for _, g in c.gaps):.0f} "
                   f"mm apart (y {c.y_lo:.2f}-{c.y_hi:.2f} m, from the crotch down), closer than the "
                   f"{1e3 * c.need:.1f} mm two layers of fabric take (2 x {1e3 * skin:.0f} mm skin + {1e3 * radius:.1f} mm "
                   f"contact radius): no run closes it on this pose (the legs must be apart)")
    return out


def run_warnings(model, integ, state, radius: float) -> list[str]:
    """cleft_warnings at the end of a run: the open pairs' midpoints at state, the body's cleft
    (computed only when some pair is open wider than HELD_OPEN_GAP)."""
    body = integ.body
    if body is None or integ.seam_group is None or state.welded.all() or len(getattr(body, "faces", ())) == 0:
        return []
    pts = model.pts
    xe = integ.embedded(state)
    gap = np.linalg.norm(xe[pts.pair_a] - xe[pts.pair_b], axis=1)
    open_ = state.welded == 0
    if not (open_ & (gap > HELD_OPEN_GAP)).any():
        return []
    skin = float(integ.opt.skin)
    c = leg_cleft(body.vertices, body.faces, skin, radius)
    if c is None:
        return []
    count, widest = cleft_seams(xe[pts.pair_a], xe[pts.pair_b], open_, pts.pair_seam, len(model.seam_names), c)
    return cleft_warnings(list(model.seam_names), count, widest, c, skin, radius)
