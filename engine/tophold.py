"""Opt-in (SimOptions.sew_top_hold): while sewing, the top edge of a bottom garment (pants, a skirt) is
held softly, per particle and vertically only, at the height the pattern places it.

Why: GarmentCode's own simulator attaches the top edge of its bottoms (the edges labelled
'lower_interface': a waistband's top, or the pants' top without one) to the waist level in y for its
first 400 frames, under 0.5 body friction (its default_sim_props.yaml, garment.py). We sew without
gravity and without friction, and the body's push on pieces squeezed onto thighs and knees that
narrow downward (0.3-1.4 N from 0.25 s, while 723 of 734 pairs are still open) slid GarmentCode's
s006 pants 49 cm down the body. engine.hold's tries hold a centre (a piece's, the garment's, the top
ring's): pinned rigidly, the light band backed off against the pants' pull. This hold is soft and
local: each held particle below its start height y0 feels an upward acceleration
omega^2 (y0 - y) - 2 omega v_y (a critically damped spring), within [0, sew_top_hold g]; omega^2 is
such that the cap is reached TOP_HOLD_REACH below y0. Above y0, nothing (the body lifts garments
onto the hips: that is not fought). Horizontal motion is free, so the seams close round the body as
before. The edge is light (0.8-2 g of a 70-150 g garment: GarmentCode's waistbands, 1-2 cm of
fabric), and the body's push on s006 reaches 1.4 N: so the cap is tens of g.

Which particles (top_edge): the hem points (outline points on no seam) within TOP_DEPTH of the
garment's highest hem point, if they go round the trunk (their xz hull holds the body's trunk axis,
engine.ringfit.BodyGirth) below TOP_BODY_FRACTION of the body's height (a neckline is higher: tops
and dresses are never held), and the grid particles those points are tied to; with
sew_top_hold_depth also every live particle starting at most that far below the edge's lowest point.

Measured (60 s CPU cap, GarmentCode's corpus on its mean_all body, a loaded host; main's row -> with
the hold at 50 g): s006 sew travel -490 -> -459 mm, 62 -> 65 crossings, length 0.8 -> 1.3 %, still
capped in the drape (depth 0.1 m: -391 mm, 82 crossings); s013 58 -> 66 mm open, still sliding
(-440 mm); with route_square off s013 ends in equilibrium, 0.62 mm, 1.61 % long, 0 crossings (0.50
mm, 1.02 % without the hold); s037 1.41 -> 1.24 mm, 8.4 -> 8.8 %, 11 -> 10 crossings, travel -57
-> -33 mm; s020 (a jumpsuit: its top edge is the neckline) is not held. At 500 g the slide stops
(s006 +19 mm, 0.74 mm, 25 crossings) but the rise is held stretched on the hips (12 % long), as with
engine.hold's centre band; s013 still slides (-208 mm, 109 mm open). The bundled trousers
41,280 -> 37,888 steps, the skirt 36,672 -> 32,960 (both at equilibrium, 0 crossings); tops and
dresses are never held (bit-identical). With route_cleft s013: equilibrium, 0.53 mm, 1.62 % (0.55 mm,
1.32 % without). Passing designs with a waistband still pass: s026 0.52 mm, 0.88 % (45,120 -> 44,672
steps), s012 (52,160 -> 54,784 steps), the gathered two-panel skirt (123,072 -> 61,952 steps).
No pass gained: opt-in.

The force is added in the step (engine.step.run_steps, before the leapfrog: true mass x the
acceleration, so mass scaling leaves it the acceleration it is), from static arrays built once
(TopHold); it acts while sewing only (Integrator.body_group passes empty arrays otherwise).
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import shapely
from numba import njit

TOP_DEPTH = 0.08  # m: hem points this near the highest one form the top edge (a curved back band dips 6.3 cm)
TOP_BODY_FRACTION = 0.75  # the top edge's mean height below this share of the body's height: a bottom's waist
# (GarmentCode's waist: 0.64 of its body; s037's 20 cm band, moved up by the ring fit, tops at 0.70), not a
# neckline (0.8-0.85)
TOP_AXIS_MARGIN = 0.03  # m: the edge's xz hull holds the trunk's axis point this far inside
TOP_HOLD_REACH = 0.02  # m: the hold's spring reaches its cap this far below the start height (50 g: omega 157
# rad/s, h omega ~ 0.006 at the 40 us sewing step)


def top_edge(model, body, skin: float, depth: float = 0.0) -> np.ndarray:
    """(k,) int64 particle indices to hold (module docstring); empty for anything but a bottom on a body."""
    none = np.zeros(0, np.int64)
    if body is None or len(getattr(body, "faces", ())) == 0:
        return none
    pts = model.pts
    hem = np.nonzero(np.asarray(pts.seam) < 0)[0]
    if len(hem) == 0:
        return none
    y = model.emb_x0[hem, 1]
    top = hem[y >= float(y.max()) - TOP_DEPTH]
    V = np.asarray(body.vertices)
    ylo, yhi = float(V[:, 1].min()), float(V[:, 1].max())
    if float(model.emb_x0[top, 1].mean()) > ylo + TOP_BODY_FRACTION * (yhi - ylo) or len(top) < 3:
        return none
    from .ringfit import body_girth
    hull = shapely.MultiPoint(model.emb_x0[top][:, [0, 2]]).convex_hull
    axis = shapely.Point(body_girth(body, skin).axis)
    if not (isinstance(hull, shapely.Polygon) and hull.contains(axis)
            and hull.exterior.distance(axis) >= TOP_AXIS_MARGIN):
        return none
    idx, w = model.emb.idx[top], model.emb.w[top]
    sel = np.unique(idx[(idx >= 0) & (w > 0)])
    if depth > 0.0:
        x0 = model.x0.reshape(-1, 3)
        live = model.mass.reshape(-1) > 0
        sel = np.union1d(sel, np.nonzero(live & (x0[:, 1] >= float(model.emb_x0[top, 1].min()) - depth))[0])
    return sel.astype(np.int64)


class TopHold:
    """The hold's static arrays for the step (engine.step's body group): particles, start heights,
    true masses, (omega^2, acceleration cap, damping rate 2 omega)."""

    def __init__(self, model, body, skin: float, accel_g: Optional[float], depth: float, free: np.ndarray,
                 g: float = 9.81):
        idx = top_edge(model, body, skin, depth) if accel_g is not None else np.zeros(0, np.int64)
        self.idx = idx[free[idx]] if len(idx) else idx
        self.y0 = np.ascontiguousarray(model.x0.reshape(-1, 3)[self.idx, 1])
        self.m = np.ascontiguousarray(model.mass.reshape(-1)[self.idx])
        cap = (accel_g or 0.0) * g
        w2 = cap / TOP_HOLD_REACH
        self.par = np.array([w2, cap, 2.0 * np.sqrt(w2)])
        self.empty = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0), self.par)

    def group(self, on: bool) -> tuple:
        """(idx, y0, m, par): the held particles if `on` and any, else none."""
        return (self.idx, self.y0, self.m, self.par) if on and len(self.idx) else self.empty


@njit(cache=True, nogil=True)
def top_hold_forces(x, v, f, idx, y0, m, par):
    """f[p, 1] += m a, a = omega^2 (y0 - y) - 2 omega v_y within [0, cap], for each held particle p below
    its start height y0 (par: omega^2, cap, 2 omega)."""
    w2, cap, c = par[0], par[1], par[2]
    for k in range(idx.shape[0]):
        p = idx[k]
        d = y0[k] - x[p, 1]
        if d > 0.0:
            a = w2 * d - c * v[p, 1]
            if a > cap:
                a = cap
            if a > 0.0:
                f[p, 1] += m[k] * a
