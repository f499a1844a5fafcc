"""A garment whose top ring (a waistband) is placed where the body is too wide for it: moved up the
body to where the ring fits, before it is built, and held there while sewing.

Why: sewing runs without gravity and without friction on the placed pieces, so a closed band
(a waistband, a belt: pieces sewn into a ring round the trunk) that is placed where the body is
wider than the band is squeezed, and on a tapering body the squeeze has a component along the
body's axis that pushes it, and the garment sewn to it, down (or up) the taper until it fits:
GarmentCode's s037 has an 84 cm waistband, 20 cm tall, placed at y 0.89-1.09 m where its body is
93-102 cm round (84 cm only at the waist, y 1.10 m); sewing dragged the shorts 61 cm down, to the
ankles (s016's skirt 56 cm, s030's 50 cm). The pattern tool placed the band by a rule of thumb;
the user would move it to the waist by hand.

What is done (fit_rings, before the model is built), with a body:
1. Loops: each piece whose world height is affine in its plane (flat, or wrapped about a vertical
   axis; within AFFINE_TOL) is cut by horizontal planes every LEVEL_STEP. A cut's ends lie on the
   outline; where an end lies on a seam, the seam's other side continues the loop (the same
   fraction along the side) on its piece, cut at that point's height. A chain of cuts that comes
   back to its start is a loop; its girth is the fabric's rest length round it (the sum of the
   cuts: darts and seams closed). A curved band (a back waistband whose edges dip more than its
   height: no level joins its side seams) is crossed from side seam to side seam at the same
   fraction of each, along the band (_band_cut; a second scan, so garments the levels trace are
   traced as before). Loops round the trunk hold the trunk's axis point
   RING_AXIS_MARGIN inside their xz polygon (a leg's or an arm's loop does not).
2. The body's girth at a height: the perimeter of the convex hull of its mesh's cross-sections
   there centred within TRUNK_REACH of the trunk's axis (trunk or legs; a band bridges hollows),
   plus 2 pi skin (the collision offset).
3. The top ring: the pieces of the highest loop round the trunk. Its misfit after a vertical shift
   dy: the largest (body girth - fabric girth) / fabric girth over its loops. Above the caller's
   tol (the seams' strain cap: a band the pulls cannot stretch round the body) at the placement,
   and with no piece reaching HANG_MARGIN above the ring (else a bodice places the garment), the
   whole garment is moved up (best_shift) to the first height where the ring fits, else to its
   least misfit above (the waist), if that is RING_GAIN better; never deeper into the body than it
   started. The pieces keep their shapes, rotations and relative places; a warning names the
   ring's pieces, the girths and the distance. Garments whose ring fits are untouched (the same
   geometry: bit-identical runs).
   Opt-in (AssembleOptions.ring_fit_all): every loop round the trunk counts, not only the top
   ring's, and one over ALL_RINGS_TOL (1 %, the pass limit on length) too tight moves the garment.
   Why: GarmentCode's s006 sews a 132 cm gathered waistband (loose by its fabric length) onto a
   pants top 93.8 cm round at y 0.93 m, on 102.4 cm of hips (9 % tight, under the 10 % strain cap:
   not moved), and GarmentCode's own simulator pulls that top up to the waist (its sim config
   attaches the 'lower_interface' edge to the waist level, y 1.088 m on mean_all, for 400 frames,
   under 0.5 body friction). Measured (60 s CPU cap, loaded host, against main's corpus row): s006
   moved 9 cm, sew travel -490 -> -120 mm, 62 -> 8 crossings, gap 1.06 -> 1.11 mm, but length
   0.8 -> 12.4 % (its crotch, placed 5-6 cm below the body's, is lifted into it: the rise is
   stretched); with sew_centre_band 0.02 too it blew up (4 back-offs); s037 (already moved 12 cm,
   13 now) with the centre band 1.41 -> 1.81 mm, 8.4 -> 7.7 %, 11 -> 10 crossings; s013, s020
   not moved. No pass gained: opt-in.
4. A moved garment sews with engine.hold's height band (sew_options, RING_HOLD_BAND): a flared
   skirt's far panels, hinging on their hems, otherwise drag the band off the waist again while
   its side seams are still open (s016, s030); opt-in (SimOptions.ring_sew_gravity), under a
   fraction of gravity, so that those panels hang from the band rather than swing up round it
   (s016's side seams closed round the arms).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Optional

import numpy as np
import shapely

from .geom import PatternGeom, PieceGeom, SideGeom

if TYPE_CHECKING:
    from .body import Body
    from .options import SimOptions

LEVEL_STEP = 0.01  # m between the horizontal cuts of a piece
AFFINE_TOL = 0.03  # m: a piece whose world height departs farther from affine in its plane is not cut (the bundled
# skirt: wrapped and tilted 9 deg, 1.8 cm)
END_TOL = 0.02  # m: a seam's far point and the cut it continues into meet within this
SEAM_TOL = 0.003  # m: a cut's end this near a seam side's range counts as on it
MAX_LOOP_CUTS = 60  # a chain longer than this is not a loop
TRUNK_REACH = 0.2  # m: body cross-sections centred this near the trunk's axis are what a ring round it wraps (legs:
# 0.10-0.17 m out on the mannequin and GarmentCode's body; arms and hands farther: 0.24-0.65 m)
RING_AXIS_MARGIN = 0.03  # m: a loop round the trunk holds the trunk's axis point this far inside
RING_SHIFT_MAX = 0.4  # m: the farthest the garment is moved up
SHIFT_STEP = 0.01  # m between the trial shifts
RING_RISE = 0.02  # the walk up stops once the misfit has risen this far above the least met
RING_GAIN = 0.05  # a shift that fits nowhere is made only if it lowers the misfit by this much
RING_HOLD_BAND = 0.1  # m: a moved garment's placed pieces are held this near their height while sewing
RING_SEW_GRAVITY = 0.3  # the tried fraction of gravity for a moved garment's sewing (SimOptions.ring_sew_gravity)
BAND_REACH = 0.1  # m: a band's loop reaches at most this far above the level it is started from (a curved band's dip)
HANG_MARGIN = 0.05  # m: a piece reaching this far above the top ring's highest loop hangs the garment
ALL_RINGS_TOL = 0.01  # ring_shift(all_rings): a loop tighter than this moves the garment (the pass limit on length)


@dataclass
class Loop:
    """A closed loop of fabric through the seams: its pieces (in order), height, girth, xz polygon."""

    pieces: tuple[int, ...]
    y: float  # m: mean world height of its cuts' ends
    girth: float  # m: rest length of fabric round it
    xz: np.ndarray  # (k, 2): its cuts' world points, in order round it


class _Cutter:
    """A piece's horizontal cuts: world height affine in its plane, y = g . uv + c (ok False if
    not), and its seam sides (each with the side it is sewn to)."""

    def __init__(self, pg: PieceGeom, geom: PatternGeom):
        self.pg, self.o = pg, pg.outline
        uv = self.o.point_at(np.linspace(0.0, self.o.length, 64, endpoint=False))
        y = pg.to_world(uv)[:, 1]
        A = np.column_stack([uv, np.ones(len(uv))])
        coef = np.linalg.lstsq(A, y, rcond=None)[0]
        self.g, self.c = coef[:2], float(coef[2])
        self.ok = float(np.abs(A @ coef - y).max()) <= AFFINE_TOL and float(np.hypot(*self.g)) > 0.3
        self.ylo, self.yhi = float(y.min()), float(y.max())
        self.sides = [(a, b) for sm in geom.seams for a, b in ((sm.a, sm.b), (sm.b, sm.a)) if a.piece == pg.index]
        # what every cut and height needs, computed once per piece (a garment's loops take ~20k cuts):
        # the same arithmetic as per call, so the same bits
        P = self.o.points
        self._h = P @ self.g + self.c  # outline points' world heights
        self._h1 = np.roll(self._h, -1)
        self._dP = np.roll(P, -1, axis=0) - P
        self._perp = np.array([-self.g[1], self.g[0]])
        self._cum = self.o.cum.tolist()
        self._memo: dict[float, list[tuple[float, float, float]]] = {}
        self.edges: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}  # _band_cut's chains by sides

    def height(self, s: float) -> float:
        """World height of the outline point at arc length s."""
        return float(self.g @ self._point(s) + self.c)

    def _point(self, s: float) -> np.ndarray:
        """Outline.point_at for one arc length, without its array overhead (the same arithmetic:
        Python's float % and bisect are numpy's mod and searchsorted on one value)."""
        o = self.o
        s = float(s) % o.length
        k = min(max(bisect.bisect_right(self._cum, s) - 1, 0), len(o.points) - 1)
        seg = o.seg_len[k]
        t = (s - o.cum[k]) / (seg if seg > 0 else 1.0)
        a = o.points[k]
        return a + (o.points[(k + 1) % len(o.points)] - a) * t

    def cuts(self, y: float) -> list[tuple[float, float, float]]:
        """The cut at world height y, each part inside the piece as (arc length of one end, of the
        other, its length): the outline's crossings of the level, in order along it, paired.
        Remembered per y: the scans retrace the same chains (with and without bands, then the ring's
        pieces alone) through the same heights."""
        got = self._memo.get(y)
        if got is None:
            got = self._memo[y] = self._cuts(y)
        return got

    def _cuts(self, y: float) -> list[tuple[float, float, float]]:
        h, h1 = self._h - y, self._h1 - y
        k = np.nonzero((h >= 0.0) != (h1 >= 0.0))[0]
        if len(k) < 2:
            return []
        hk = h[k]
        t = hk / (hk - h1[k])
        X = self.o.points[k] + t[:, None] * self._dP[k]
        s = self.o.cum[k] + t * self.o.seg_len[k]
        order = np.argsort(X @ self._perp)
        X, s = X[order], s[order]
        out = []
        for i in range(0, len(s) - 1, 2):
            dx = X[i + 1] - X[i]
            d = math.sqrt(dx.dot(dx))  # np.linalg.norm's own arithmetic for a vector
            if d > 1e-6:
                out.append((float(s[i]), float(s[i + 1]), d))
        return out

    def near(self, s: float, s2: float) -> bool:
        """Arc lengths s and s2 on the outline within END_TOL (round the closed outline)."""
        d = abs(s - s2) % self.o.length
        return min(d, self.o.length - d) <= END_TOL


def _on_side(s: float, side: SideGeom, L: float) -> Optional[float]:
    """The fraction along `side` of arc length s on its piece (perimeter L), or None if off it."""
    f = ((s - side.s0) * side.direction) % L
    if f <= side.length + SEAM_TOL:
        return min(f, side.length) / side.length if side.length > 0 else 0.0
    if L - f <= SEAM_TOL:
        return 0.0
    return None


def _across(cutters: list[_Cutter], piece: int, s: float) -> Optional[tuple[int, float]]:
    """The seam partner (piece, arc length) of arc length s on `piece`'s outline, or None."""
    for a, b in cutters[piece].sides:
        f = _on_side(s, a, cutters[piece].o.length)
        if f is not None and cutters[b.piece].ok:
            return b.piece, (b.s0 + b.direction * f * b.length) % cutters[b.piece].o.length
    return None


def _side_span(side: SideGeom, L: float) -> tuple[float, float]:
    """(arc length where `side` starts in the outline's order, its length)."""
    return (side.s0 if side.direction > 0 else (side.s0 - side.length) % L), side.length


def _band_cut(cutters: list[_Cutter], piece: int, s: float, within: Optional[frozenset] = None
              ) -> Optional[tuple[float, float, float]]:
    """A cut across a curved band from arc length s on a seam side to the same fraction of the
    piece's opposite seam side (the one farthest round the outline), or None: (s, its far end, its
    rest length along the band, between the two outline chains that join the sides). Why: a band
    whose sagitta is more than its height (GarmentCode's curved back waistbands: s006's wb_back is
    6 cm tall, its edges dip 6.3 cm at the centre back) has no horizontal level from one side seam
    to the other; every level leaves it by its top or bottom edge."""
    ct = cutters[piece]
    L = ct.o.length
    on = [(i, a, f) for i, (a, _) in enumerate(ct.sides) if (f := _on_side(s, a, L)) is not None]
    if not on:
        return None
    iA, A, f = on[0]
    a0, la = _side_span(A, L)
    g = f if A.direction > 0 else 1.0 - f  # s's fraction along A in the outline's order
    far = [(abs(((_side_span(a, L)[0] + a.length / 2) - (a0 + la / 2)) % L - L / 2), i, a)
           for i, (a, b) in enumerate(ct.sides)
           if a is not A and cutters[b.piece].ok and (within is None or b.piece in within)]
    if not far or la <= 0.0:
        return None
    _, iC, C = min(far, key=lambda t: t[0])
    c0, lc = _side_span(C, L)
    if (iA, iC) not in ct.edges:  # the two outline chains between A and C (whatever s is along A)
        t = np.linspace(0.0, 1.0, 65)
        ct.edges[iA, iC] = (ct.o.point_at((a0 + la + t * ((c0 - a0 - la) % L)) % L),  # A's end to C's start
                            ct.o.point_at((a0 - t * ((a0 - c0 - lc) % L)) % L))  # A's start back to C's end
    near_edge, far_edge = ct.edges[iA, iC]
    P = g * near_edge + (1.0 - g) * far_edge
    return s, (c0 + (1.0 - g) * lc) % L, float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum())


def _trace(cutters: list[_Cutter], start: int, part: tuple[float, float, float],
           seen: set[tuple[int, int]], within: Optional[frozenset] = None, bands: bool = False) -> Optional[Loop]:
    """Follow the seams from the cut `part` of piece `start` round to it again (a Loop), or None
    (also if it enters a piece not `within`). Adds every (piece, level) it cuts to `seen` (a loop,
    or a chain that ends, is the same from any of its cuts). bands: where a piece's level leaves it
    by a free edge, cross it as a band (_band_cut) instead, and return only loops that did (a
    chain from a free edge is none: it cannot close)."""
    piece, (s_in, s_out, length) = start, part
    if bands and _across(cutters, start, s_in) is None:
        return None
    pieces, ends, crossed = [start], [(start, s_in), (start, s_out)], False
    for _ in range(MAX_LOOP_CUTS):
        nxt = _across(cutters, piece, s_out)
        if nxt is None:
            return None
        piece, s = nxt
        if within is not None and piece not in within:
            return None
        ct = cutters[piece]
        y = ct.height(s)
        seen.add((piece, math.floor(y / LEVEL_STEP)))
        if piece == start and ct.near(s, part[0]):
            if bands and not crossed:
                return None
            W = np.vstack([cutters[k].pg.to_world(cutters[k]._point(q)[None]) for k, q in ends])
            return Loop(tuple(pieces), float(W[:, 1].mean()), length, W[:, [0, 2]])
        cut = [c for c in ct.cuts(y) if ct.near(c[0], s) or ct.near(c[1], s)]
        c = cut[0] if cut else None
        s_in, s_out = ((c[0], c[1]) if ct.near(c[0], s) else (c[1], c[0])) if c else (s, s)
        if bands and (c is None or _across(cutters, piece, s_out) is None):  # the level leaves by a free edge
            c, crossed = _band_cut(cutters, piece, s, within), True
            s_in, s_out = (s, c[1]) if c else (s, s)
        if c is None:
            return None
        pieces.append(piece)
        ends += [(piece, s_in), (piece, s_out)]
        length += c[2]
    return None


def garment_loops(geom: PatternGeom, only: Optional[frozenset] = None,
                  first: Optional[Callable[[Loop], bool]] = None, cutters: Optional[list[_Cutter]] = None
                  ) -> list[Loop]:
    """Every loop (module docstring, step 1), each found once, scanning the levels from the top
    down: from the first of its pieces cut at a level that no loop or chain found before has cut;
    then, in a second scan, the loops that cross a curved band (_trace's bands: none of the first
    scan's). only: the loops through these pieces alone; first(loop) true: return [the highest such
    loop] (each scan stops at its first). cutters: geom's _Cutters, to share their cuts between calls."""
    cutters = [_Cutter(pg, geom) for pg in geom.pieces] if cutters is None else cutters
    loops: list[Loop] = []
    hits: list[Loop] = []
    levels = sorted(((float(y), k) for k, ct in enumerate(cutters) if ct.ok and (only is None or k in only)
                     for y in np.arange(ct.ylo + LEVEL_STEP / 2, ct.yhi, LEVEL_STEP)), reverse=True)
    for bands in (False, True):
        seen: set[tuple[int, int]] = set()
        for y, k in levels:
            if hits and hits[-1].y >= y + BAND_REACH:  # nothing this scan finds from here is higher
                break
            if (k, math.floor(y / LEVEL_STEP)) in seen:
                continue
            lps = [lp for part in cutters[k].cuts(y) if (lp := _trace(cutters, k, part, seen, only, bands))]
            found = [lp for lp in lps if first is not None and first(lp)]
            if found:
                hits.append(found[0])
                break
            loops += lps
    if first is not None:
        return [max(hits, key=lambda lp: lp.y)] if hits else []
    return loops


def ring_loops(geom: PatternGeom, axis: np.ndarray) -> list[Loop]:
    """The top ring's loops round the trunk (top_ring of all of them), found without tracing the
    pieces below it: the highest loop round the trunk names the ring's pieces, then only those
    are cut."""
    cutters = [_Cutter(pg, geom) for pg in geom.pieces]
    found = garment_loops(geom, first=lambda lp: bool(round_trunk([lp], axis)), cutters=cutters)
    if not found:
        return []
    top = frozenset(found[0].pieces)
    return [lp for lp in round_trunk(garment_loops(geom, only=top, cutters=cutters), axis)
            if frozenset(lp.pieces) == top]


class MeshSlicer:
    """A mesh's cross-sections by the levels of its y coordinate (engine.limbfit slices a body
    turned so that a limb's axis is y)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.V = np.asarray(vertices, np.float64)
        self.F = np.asarray(faces, np.int64)
        fy = self.V[self.F, 1]
        self.fy_lo, self.fy_hi = fy.min(axis=1), fy.max(axis=1)
        self.ylo, self.yhi = float(self.V[:, 1].min()), float(self.V[:, 1].max())

    def sections(self, y: float) -> list[np.ndarray]:
        """The body's cross-sections at height y: each connected cut as its xz points (k, 2). Each
        face that the level crosses gives the segment between its two crossed edges; an edge's
        point is computed from its lower-numbered vertex, so both faces on it give the same."""
        F = self.F[(self.fy_lo < y) & (self.fy_hi >= y)]
        if len(F) == 0:
            return []
        E = np.stack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], axis=1)  # (m, 3, 2) vertex ids
        E = np.sort(E, axis=2)
        a, b = self.V[E[..., 0]], self.V[E[..., 1]]
        da, db = a[..., 1] - y, b[..., 1] - y
        cross = (da >= 0.0) != (db >= 0.0)
        t = np.where(cross, da / np.where(cross, da - db, 1.0), 0.0)
        P = a + t[..., None] * (b - a)
        keep = cross.sum(axis=1) == 2
        order = np.argsort(~cross[keep], axis=1, kind="stable")[:, :2]
        seg = np.take_along_axis(P[keep][..., [0, 2]], order[..., None], axis=1)  # (m, 2, 2)
        # the cut's segments joined into connected cuts (ends snapped to 1 um so they meet exactly)
        merged = shapely.line_merge(shapely.multilinestrings(shapely.linestrings(np.round(seg, 6))))
        return [shapely.get_coordinates(g) for g in shapely.get_parts(merged) if shapely.get_num_points(g) > 2]


class BodyGirth(MeshSlicer):
    """The body's convex girth round its trunk (or legs) at a height (module docstring, step 2),
    from its mesh's horizontal cross-sections (cached per LEVEL_STEP)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, skin: float = 0.0):
        super().__init__(vertices, faces)
        self.skin = float(skin)
        self._girth: dict[int, float] = {}
        self.axis = np.zeros(2)
        H = self.yhi - self.ylo
        cs = [_centre(max(s, key=len)) for f in (0.52, 0.58, 0.64, 0.70) if (s := self.sections(self.ylo + f * H))]
        if cs:  # the trunk's axis point: the largest cross-section's centre, hips to chest (arms are smaller)
            self.axis = np.mean(cs, axis=0)

    def girth(self, y: float) -> float:
        """m: the perimeter of the convex hull of the cross-sections at y (rounded to LEVEL_STEP)
        centred within TRUNK_REACH of the trunk's axis, plus 2 pi skin; 0 where there are none."""
        k = int(round(y / LEVEL_STEP))
        if k not in self._girth:
            near = [p for p in self.sections(k * LEVEL_STEP) if np.linalg.norm(_centre(p) - self.axis) <= TRUNK_REACH]
            self._girth[k] = (float(shapely.MultiPoint(np.vstack(near)).convex_hull.length) + 2.0 * math.pi * self.skin
                              if near else 0.0)
        return self._girth[k]


_GIRTHS: dict[tuple[str, float], BodyGirth] = {}  # (body content hash, skin) -> its BodyGirth
GIRTHS_KEPT = 4  # bodies whose girths stay cached


def body_girth(body: "Body", skin: float) -> BodyGirth:
    """The body's BodyGirth, built once per body (content hash) and skin: its axis slices and the
    girths met so far depend on nothing else, and building them was ~0.05 s of every job."""
    key = (body.content_hash, float(skin))
    if not body.content_hash:
        return BodyGirth(body.vertices, body.faces, skin)
    if key not in _GIRTHS:
        if len(_GIRTHS) >= GIRTHS_KEPT:
            _GIRTHS.pop(next(iter(_GIRTHS)))
        _GIRTHS[key] = BodyGirth(body.vertices, body.faces, skin)
    return _GIRTHS[key]


def _centre(p: np.ndarray) -> np.ndarray:
    """The centre of a cross-section's points (k, 2): the middle of their bounding box."""
    return (p.min(axis=0) + p.max(axis=0)) / 2


def round_trunk(loops: list[Loop], axis: np.ndarray) -> list[Loop]:
    """The loops round the trunk: their xz polygon holds the trunk's axis point RING_AXIS_MARGIN
    inside (a leg's or an arm's loop does not)."""
    out = []
    pt = shapely.Point(axis)
    for lp in loops:
        poly = shapely.Polygon(lp.xz).buffer(0)
        if isinstance(poly, shapely.Polygon) and poly.contains(pt) and poly.exterior.distance(pt) >= RING_AXIS_MARGIN:
            out.append(lp)
    return out


def misfit(rings: list[Loop], body: BodyGirth, dy: float) -> float:
    """The largest (body girth - fabric girth) / fabric girth over the loops moved by dy (-1: none)."""
    return max((body.girth(lp.y + dy) / lp.girth - 1.0 for lp in rings if lp.girth > 0), default=-1.0)


def top_ring(rings: list[Loop]) -> list[Loop]:
    """The loops of the highest ring (the set of pieces whose loop is highest): what the garment
    hangs from unless pieces reach above it."""
    if not rings:
        return []
    top = frozenset(max(rings, key=lambda lp: lp.y).pieces)
    return [lp for lp in rings if frozenset(lp.pieces) == top]


def _garment_points(geom: PatternGeom) -> np.ndarray:
    """(k, 3) world points on every piece: its outline and a grid over its inside."""
    out = []
    for pg in geom.pieces:
        o = pg.outline.point_at(np.linspace(0.0, pg.outline.length, 64, endpoint=False))
        lo, hi = o.min(axis=0), o.max(axis=0)
        g = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 10), np.linspace(lo[1], hi[1], 10)), -1).reshape(-1, 2)
        out.append(pg.to_world(np.vstack([o, g[shapely.contains_xy(pg.polygon, g[:, 0], g[:, 1])]])))
    return np.vstack(out)


def best_shift(top: list[Loop], body: BodyGirth, clear: Optional[Callable[[float], bool]] = None
               ) -> tuple[float, float]:
    """(dy, misfit there): walking up from the placement in SHIFT_STEP steps to RING_SHIFT_MAX, the
    first shift where the ring fits (misfit <= 0: nothing to stretch), else the least misfit met
    before it rises RING_RISE above it again (the narrowest place above: the waist); only shifts
    where clear(dy) (the garment no deeper in the body than at its placement) count. dy 0: none is
    RING_GAIN better than the placement."""
    m0 = misfit(top, body, 0.0)
    best, m_best = 0.0, m0
    for dy in np.arange(SHIFT_STEP, RING_SHIFT_MAX + 1e-9, SHIFT_STEP):
        m = misfit(top, body, float(dy))
        if m > m_best + RING_RISE:
            break
        if clear is not None and not clear(float(dy)):
            continue
        if m < m_best:
            best, m_best = float(dy), m
        if m <= 0.0:
            break
    return (best, m_best) if m0 - m_best >= RING_GAIN else (0.0, m0)


def fit_rings(geom: PatternGeom, body: Optional["Body"], skin: float, tol: float,
              all_rings: bool = False) -> PatternGeom:
    """The pattern with the garment moved to where its top ring fits (module docstring, steps 1-3),
    what was done (or why not) in its placement_warnings; geom itself when the ring fits or there
    is none round the trunk. body: engine.body.Body (its mesh and signed distance); skin: the
    collision offset (m); tol: the misfit a ring may take (the seams' strain cap); all_rings:
    every loop round the trunk counts, at tol ALL_RINGS_TOL (ring_shift)."""
    dy, notes = ring_shift(geom, body, skin, tol, all_rings)
    if not notes:
        return geom
    pieces = [dataclasses.replace(pg, translation=pg.translation + np.array([0.0, dy, 0.0])) for pg in geom.pieces] \
        if dy else geom.pieces
    return dataclasses.replace(geom, pieces=pieces, placement_warnings=[*geom.placement_warnings, *notes],
                               ring_shift=geom.ring_shift + dy)


def sew_options(geom: PatternGeom, sim: "SimOptions") -> "SimOptions":
    """The SimOptions to sew a garment with: if fit_rings moved it, each piece placed on the body is
    held within RING_HOLD_BAND of its new height while sewing (engine.hold; unless the caller set a
    band), so that the far pieces' pulls do not drag it off again (measured: s016 -282 -> -114 mm,
    s030 -639 -> -118 mm of travel; garments not moved sew as before); and, opt-in
    (sim.ring_sew_gravity > 0, where sim.sew_gravity is 0), it sews under that fraction of gravity.
    Why: sewn without gravity, s016's ten flared panels (placed upright at the hem's radius, hem
    corners touching) hinge on their hem seams with nothing to say which way is down; they swung up
    round the held band (hem at y 1.1 m, over the forearms) and two side seams closed round the
    arms, 60-70 mm open at their caps, sewing "not closing". Corpus, 60 s CPU cap, loaded host, at
    RING_SEW_GRAVITY (0.3): s016 69.5 -> 0.61 mm, 91 -> 6 crossings, length 7.8 -> 3.5 % (150 s
    cap: equilibrium at 5.28 s, 0.69 mm, 5.0 % long, 4.3 % of it body stretch); s037
    1.23 -> 1.01 mm, 8.5 -> 8.2 %, 10 crossings as before; but s030 (its band 15 % too tight
    anywhere) went from all welded, 0.73 mm, 0 crossings to still sewing at the cap (2.5 mm, 44
    crossings): so it stays off (at 0.1 g s016 stays 69.7 mm open and s030 still sews at the cap).
    Only moved garments: they hang from a ring (fit_rings moves no
    garment a bodice places); every other run is unchanged either way."""
    if geom.ring_shift == 0.0:
        return sim
    band = RING_HOLD_BAND if sim.sew_height_band is None else sim.sew_height_band
    gravity = sim.ring_sew_gravity if sim.sew_gravity == 0.0 else sim.sew_gravity
    return dataclasses.replace(sim, sew_height_band=band, sew_gravity=gravity)


def ring_shift(geom: PatternGeom, body: Optional["Body"], skin: float, tol: float,
               all_rings: bool = False) -> tuple[float, list[str]]:
    """(dy, warnings) for fit_rings: how far up to move the garment (m, 0: not) and why. all_rings
    (AssembleOptions.ring_fit_all): the misfit is the largest over every loop round the trunk (a
    trouser's top under a gathered waistband, whose fabric length says nothing of the ring it is
    sewn into), against ALL_RINGS_TOL (what a seam line may end long, not what the pulls stretch)."""
    if body is None or len(getattr(body, "faces", ())) == 0:
        return 0.0, []
    bg = body_girth(body, skin)
    top = round_trunk(garment_loops(geom), bg.axis) if all_rings else ring_loops(geom, bg.axis)
    tol = min(tol, ALL_RINGS_TOL) if all_rings else tol
    m0 = misfit(top, bg, 0.0)
    if not top or m0 <= tol:
        return 0.0, []
    names = ", ".join(geom.pieces[k].name for k in sorted(set(top[0].pieces)))
    worst = max(top, key=lambda lp: bg.girth(lp.y) / lp.girth)
    what = (f"placement: the closed ring of pieces {names} is {worst.girth * 100:.1f} cm round at y {worst.y:.2f} m, "
            f"where the body is {bg.girth(worst.y) * 100:.1f} cm round ({m0 * 100:.0f} % too tight, over the "
            f"{tol * 100:.0f} % {'a seam line may end long' if all_rings else 'its seams stretch it'}: sewing would "
            f"squeeze it, and the garment, along the body)")
    y_top = max(lp.y for lp in top)
    above = [pg.name for pg in geom.pieces if float(pg.to_world(pg.outline.points)[:, 1].max()) > y_top + HANG_MARGIN]
    if above:  # a bodice places the garment (no warning: at the armpits the girth takes in the arms)
        return 0.0, []
    P = _garment_points(geom)
    phi0 = float(body.sample(P)[0].min())
    dy, m = best_shift(top, bg, lambda d: float(body.sample(P + np.array([0.0, d, 0.0]))[0].min()) >= min(phi0, skin))
    if dy == 0.0:
        return 0.0, [f"{what}; not moved: no height up to {RING_SHIFT_MAX * 100:.0f} cm above fits it better"]
    there = "it fits" if m <= 0.0 else f"it is {m * 100:.0f} % too tight at most (the least above)"
    return dy, [f"{what}; the garment is moved {dy * 100:.0f} cm up the body, where {there}"]
