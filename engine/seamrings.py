"""Closed seam rings round the trunk that the body is too big for: the seam length error they force.

Why: a seam that closes into a ring round the trunk (a waist seam: a waistband sewn to a skirt,
front and back) cannot lie anywhere on a rigid body shorter than the body's girth there. Its
seam lines are measured against their designed length l_s = min(l^I, l^II) per seam
(engine.metrics), so the ring's designed length is the sum of its seams' l_s: GarmentCode's
s031 (an asymmetric circle skirt) splits its 84.3 cm skirt top 42.2 / 42.2 cm front / back and its
84.3 cm waistband 45.2 / 39.1 cm, and stitches front to front, back to back: as sewn the ring is
42.2 + 39.1 = 81.3 cm, where GarmentCode's body is at least 84.1 cm round (its waist's convex hull,
y 1.11 m) at every height: held level, the ring must stretch 3.4 % wherever it sits, and no
simulator can bring its seam length error under the 1 % a pass allows (run, tilted 1.5 cm front to
back and pressed 0.4 mm into the contact offset, it reads 2.4-2.9 %: still a miss). That is the
pattern's fit, not the sewing: the run says so (a warning naming the ring's seams and pieces, its
length, the body's least girth and where) instead of leaving a length miss to be chased in the
engine.

What is measured (seam_rings, ring_fits):
1. Seam ends meet at garment points (engine.seamlines: sewn end pairs and ends that coincide on
   their piece). A ring is a cycle of seams, each between two different pieces, that continue one
   another across one divide: at a garment point the next seam's pieces are the current one's or
   joined to them by a seam that ends there (a side seam), on the same side each. Its xz polygon
   (the seams' placed midpoints) must hold the body's trunk axis (engine.ringfit.round_trunk).
2. The body's girth at a height: engine.ringfit.BodyGirth (the convex hull of the trunk's
   cross-sections, plus 2 pi skin; the metric takes skin 0, the body's surface, as a tight seam
   presses into the contact offset): a closed curve round a horizontal cross-section is at least
   that long. Once the ring is sewn (every gap of its seams
   within RING_CLOSED: where the flat pieces are placed says nothing of where it forms), its least
   over the heights it can reach from where it ended without passing a wider part of the body
   (basin_min: a waist ring cannot pass the bust to the neck), against l: the least length error
   its lines take together, held level (RingFit.forced; a tilted ring can take a little less).
3. A band: two rings sewn to the same pieces on facing sides (a waistband's top and bottom seams),
   its height h their distance on those pieces: where the upper ring sits at y the lower one sits
   at y - h, and the band's misfit is the larger of the two rings'. GarmentCode's s014 sews an
   84.2 cm waistband, 4.7 cm tall, between an 84.2 cm bodice and its skirt: each ring alone fits
   the waist (84.1 cm: -0.2 %), but the band's two edges cannot both sit there: +1.0 %.
   A ring's side pieces with a free edge at one distance from it (a hoodie's hem band, s024: 84.3 cm,
   15.7 cm tall: +6.1 %) are a band with that hem; the hem is not a seam and may take the strain, so such a
   band is named only past HEM_TOL and is not in the metric.
4. Rings round a limb (engine.limbfit) and crotches below a trunk ring (engine.crotchfit) are judged
   by those modules and named here the same way.
Diagnostic only: nothing in the run changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

MAX_RING_SEAMS = 64
RING_CLOSED = 0.01  # m: a ring is judged once sewn: every gap of its seams within this (not where it was placed)
HEM_TOL = 0.03  # a hem band is named where its fabric must stretch more than this (a hem may take some: s026's
# waistband, 0.9 % at its free top edge, passes at 0.74 %; s024's hoodie hem band, 6.1 %, reads 2.6 %)
HEM_SPREAD = 0.2  # a band's hem lies at one distance from its ring: the interquartile range within this of it


@dataclass(frozen=True)
class SeamRing:
    seams: tuple[int, ...]  # seam indices, in order round the ring
    length: float  # m: sum of the seams' l_s (what their seam lines are measured against)
    sides: tuple[float, float] = (0.0, 0.0)  # m: the designed edge length on each side of the divide
    pieces: tuple[frozenset, frozenset] = (frozenset(), frozenset())  # the pieces on each side
    rev: tuple[bool, ...] = ()  # per seam: walked from its last bonding pair to its first


def _meet(model) -> tuple[np.ndarray, dict[int, list[int]]]:
    """(S, 2) garment point of each seam's first and last end, and the seams ending at each point."""
    from .seamlines import _ends, _garment_points
    ends = _ends(model)
    g = _garment_points(model, ends)
    G = np.array([[g[int(e[0])], g[int(e[1])]] for e in ends], np.int64).reshape(-1, 2)
    at: dict[int, list[int]] = {}
    for s, (p, q) in enumerate(G):
        for n in {int(p), int(q)}:
            at.setdefault(n, []).append(s)
    return G, at


def _tangent(model, s: int, piece: int, node_end: int, into: bool) -> Optional[np.ndarray]:
    """Unit direction in `piece`'s plane of seam s's side on it at its end node_end (0 first, 1
    last): into the seam from that end (into) or arriving at it; None if s has no side on it."""
    pts = model.pts
    a, b = (int(v) for v in model.seam_pieces[s])
    if piece not in (a, b):
        return None
    uv = pts.uv[pts.side_points(s, 0 if piece == a else 1)]
    if len(uv) < 2:
        return None
    d = uv[1] - uv[0] if node_end == 0 else uv[-2] - uv[-1]  # away from the end, into the seam
    n = float(np.linalg.norm(d))
    return (d if into else -d) / n if n > 0 else None


def _next(model, at: dict[int, list[int]], G: np.ndarray, s: int, node: int, up: int, low: int
          ) -> Optional[tuple[int, int, int]]:
    """The seam continuing seam s (pieces up | low) across its divide at garment point `node`,
    oriented (seam, its up piece, its low piece): its pieces are s's or joined to them by a seam
    ending there, on the same side each; of several, the one whose edge on a piece it shares
    with s goes on straightest from s's there (at a centre back both the back waist seam and the
    centre back seam qualify: the waist seam continues the band's edge). None if there is none."""
    sp = model.seam_pieces
    across = frozenset((up, low))
    joined = {frozenset(int(v) for v in sp[t]) for t in here if sp[t][0] != sp[t][1]} - {across} \
        if (here := at.get(node, [])) else set()

    def near(p: int, q: int) -> bool:
        return p == q or frozenset((p, q)) in joined

    end_s = 1 if G[s, 1] == node else 0
    out = []
    for t in here:
        a, b = (int(v) for v in sp[t])
        if t == s or a == b:
            continue
        end_t = 0 if G[t, 0] == node else 1
        for u, v in ((a, b), (b, a)):
            if near(u, up) and near(v, low) and u != low and v != up:
                score = [float(d_in @ d_out) for p in {up, low} & {u, v}
                         if (d_in := _tangent(model, s, p, end_s, False)) is not None
                         and (d_out := _tangent(model, t, p, end_t, True)) is not None]
                out.append((sum(score) / len(score) if score else -2.0, t, u, v))
    if not out:
        return None
    _, t, u, v = max(out)
    return t, u, v


def seam_rings(model) -> list[SeamRing]:
    """Every closed ring of seams (module docstring, step 1, without the trunk test), each once."""
    S = len(model.seam_names)
    if S == 0:
        return []
    G, at = _meet(model)
    rings, seen = [], set()
    for s0 in range(S):
        a0, b0 = (int(v) for v in model.seam_pieces[s0])
        if a0 == b0:
            continue
        s, node, up, low, path, ups, rev = s0, int(G[s0, 1]), a0, b0, [s0], [0], [False]
        for _ in range(MAX_RING_SEAMS):
            nxt = _next(model, at, G, s, node, up, low)
            if nxt is None:
                break
            s, up, low = nxt
            if s == s0:
                key = frozenset(path)
                if key not in seen:
                    seen.add(key)
                    rings.append(_ring(model, path, ups, rev))
                break
            if s in path:
                break
            path.append(s)
            ups.append(0 if int(model.seam_pieces[s][0]) == up else 1)
            rev.append(bool(G[s, 1] == node and G[s, 0] != node))
            node = int(G[s, 0] if rev[-1] else G[s, 1])
    return rings


def _edge_length(model, s: int, side: int) -> float:
    """m: the designed length of seam s's side (0: a, 1: b) through its bonding particles."""
    uv = model.pts.uv[model.pts.side_points(s, side)]
    return float(np.linalg.norm(np.diff(uv, axis=0), axis=1).sum())


def _ring(model, path: list[int], ups: list[int], rev: list[bool]) -> SeamRing:
    """The SeamRing of seams `path`, ups[i]: the side (0 a, 1 b) of path[i] on the divide's first
    side, rev[i]: path[i] walked backwards."""
    L = (sum(_edge_length(model, s, u) for s, u in zip(path, ups)),
         sum(_edge_length(model, s, 1 - u) for s, u in zip(path, ups)))
    P = (frozenset(int(model.seam_pieces[s][u]) for s, u in zip(path, ups)),
         frozenset(int(model.seam_pieces[s][1 - u]) for s, u in zip(path, ups)))
    return SeamRing(tuple(path), float(sum(model.pts.seam_ls[s] for s in path)), L, P, tuple(rev))


def _ring_points(model, xe: np.ndarray, ring: SeamRing) -> np.ndarray:
    """The midpoints of the ring's bonding pairs (k, 3), in order round it (as engine.metrics'
    seam lines take them, seam by seam)."""
    pts, out = model.pts, []
    for s, r in zip(ring.seams, ring.rev or (False,) * len(ring.seams)):
        sel = np.nonzero(pts.pair_seam == s)[0]
        a, b = pts.pair_a[sel], pts.pair_b[sel]
        o = np.argsort(pts.order[a], kind="stable")
        mid = 0.5 * (xe[a[o]] + xe[b[o]])
        out.append(mid[::-1] if r else mid)
    return np.vstack(out)


@dataclass(frozen=True)
class RingFit:
    ring: SeamRing
    y0: float  # m: its placed mean height
    y1: float  # m: its final mean height
    girth_min: float  # m: the body's girth (at `skin`) where it fits best (a band: at its ring)
    y_min: float  # m: that height
    girth_end: float  # m: the body's girth at its final height
    forced: float  # the least length error it takes there (> 0: too small everywhere it can reach)
    lower: Optional[SeamRing] = None  # a band: the ring below it, sewn to the same pieces
    height: float = 0.0  # m: a band's height (between the two rings, in its pieces' plane)
    forced_lower: float = 0.0  # a band: the lower ring's length error where the band fits best
    limb: str = ""  # a ring round a limb (engine.limbfit): "arm" or "leg"; y_min is then m along it from y1's point
    reach: tuple[float, float] = (0.0, 0.0)  # a limb ring: m along the limb it can go from where it ends (-, +)


def basin_min(f: Callable[[float], float], y: float, lo: float, hi: float) -> tuple[float, float]:
    """(f, height): the least of f (a ring's misfit at a height) over the heights a ring at y
    reaches without passing one where f is above f(y) (walking up and down in LEVEL_STEP steps
    within (lo, hi): a ring cannot slide over a part of the body wider than where it is, as a waist
    ring cannot pass the bust to the neck); f is nan where the body has no section."""
    from .ringfit import LEVEL_STEP
    f0 = f(y)
    best = (f0, y)
    if np.isnan(f0):
        return np.inf, y
    for step in (LEVEL_STEP, -LEVEL_STEP):
        z = y + step
        while lo < z < hi:
            v = f(z)
            if np.isnan(v) or v > f0:
                break
            best = min(best, (v, z))
            z += step
    return best


def _misfit(bg, length: float) -> Callable[[float], float]:
    """A ring's misfit at a height: body girth / length - 1 (nan: no section there)."""
    return lambda y: g / length - 1.0 if (g := bg.girth(y)) > 0 else np.nan


def _band_height(model, upper: SeamRing, lower: SeamRing, shared: frozenset) -> float:
    """m: the distance between two rings' edges on the pieces between them, in their plane: per
    piece the median over the lower ring's points of the nearest upper ring point, mean over pieces."""
    pts = model.pts
    hs = []
    for p in shared:
        A = pts.uv[np.isin(pts.seam, upper.seams) & (pts.piece == p)]
        B = pts.uv[np.isin(pts.seam, lower.seams) & (pts.piece == p)]
        if len(A) and len(B):
            hs.append(float(np.median(np.linalg.norm(B[:, None] - A[None], axis=2).min(axis=1))))
    return float(np.mean(hs)) if hs else 0.0


def _hem(model, pieces: frozenset, ring: SeamRing) -> Optional[tuple[SeamRing, float, float]]:
    """A band's free edge opposite a ring (s024's hoodie hem band): the hem points of the ring's
    side pieces as a SeamRing with no seams (its length: their runs, each one spacing longer at both
    ends, where a corner's bonding particle ends it), its distance from the ring in their plane and
    its placed mean height; None unless they lie at one distance from the ring (interquartile range within
    HEM_SPREAD of the median: a bodice's neckline and armholes do not)."""
    pts = model.pts
    L, d, ys = 0.0, [], []
    for p in pieces:
        sel = np.nonzero((pts.piece == p) & (pts.seam < 0))[0]
        A = pts.uv[np.isin(pts.seam, ring.seams) & (pts.piece == p)]
        if len(sel) < 2 or not len(A):
            return None
        uv = pts.uv[sel[np.argsort(pts.s[sel], kind="stable")]]
        step = np.linalg.norm(np.diff(uv, axis=0), axis=1)
        gap = step > 3.0 * np.median(step)
        L += float(step[~gap].sum() + np.median(step) * 2 * (1 + gap.sum()))
        d.append(np.linalg.norm(uv[:, None] - A[None], axis=2).min(axis=1))
        ys.append(model.emb_x0[sel, 1])
    d = np.concatenate(d)
    q1, h, q3 = np.percentile(d, [25, 50, 75])
    if h <= 0.0 or q3 - q1 > HEM_SPREAD * h:
        return None
    return SeamRing((), L, (L, L), (pieces, frozenset())), float(h), float(np.concatenate(ys).mean())


def ring_fits(model, xe: np.ndarray, body, skin: float) -> list[RingFit]:
    """Every seam ring round the trunk with the body's girth it meets, and every band between two of
    them (module docstring, steps 2 and 3); every other sewn ring round a limb (engine.limbfit); every
    crotch between the legs below a trunk ring (engine.crotchfit)."""
    from .crotchfit import crotch_fits
    from .limbfit import limb_fit
    from .ringfit import Loop, body_girth, round_trunk
    if body is None or len(getattr(body, "faces", ())) == 0:
        return []
    bg = body_girth(body, skin)
    found, limbs = [], []
    for ring in seam_rings(model):
        P0, P1 = _ring_points(model, model.emb_x0, ring), _ring_points(model, xe, ring)
        sel = np.isin(model.pts.pair_seam, ring.seams)
        gap = np.linalg.norm(xe[model.pts.pair_a[sel]] - xe[model.pts.pair_b[sel]], axis=1).max()
        if gap > RING_CLOSED or ring.length <= 0:
            continue
        if round_trunk([Loop((), 0.0, ring.length, P0[:, [0, 2]])], bg.axis):
            found.append((ring, float(P0[:, 1].mean()), float(P1[:, 1].mean())))
        elif (lf := limb_fit(model, xe, body, ring, P0, P1, skin, 0.5 * (bg.ylo + bg.yhi))) is not None:
            limbs.append(RingFit(ring, **lf))
    out = []
    for ring, y0, y1 in found:
        f, y = basin_min(_misfit(bg, ring.length), y1, bg.ylo, bg.yhi)
        if np.isfinite(f):
            out.append(RingFit(ring, y0, y1, bg.girth(y), y, bg.girth(y1), f))
    for (up, u0, u1), (lo, l0, l1) in ((a, b) for a in found for b in found if a[1] > b[1]):
        shared = next((a & b for a in up.pieces for b in lo.pieces if a & b), frozenset())
        h = _band_height(model, up, lo, shared) if shared else 0.0
        if h <= 0.0:
            continue
        fu, fl = _misfit(bg, up.length), _misfit(bg, lo.length)
        f, y = basin_min(lambda z: max(fu(z), fl(z - h)), u1, bg.ylo + h, bg.yhi)
        if np.isfinite(f):
            out.append(RingFit(up, u0, u1, bg.girth(y), y, bg.girth(u1), f, lo, h, fl(y - h)))
    paired = {p for a, _, _ in found for b, _, _ in found if a is not b for x in a.pieces for y in b.pieces
              for p in x & y}
    for ring, y0, y1 in found:
        for side in ring.pieces:
            hem = _hem(model, side, ring) if side and not side & paired else None
            if hem is None:
                continue
            ring_h, h, yh = hem
            dz = -h if yh < y0 else h  # the hem's height above the ring
            fr, fh = _misfit(bg, ring.length), _misfit(bg, ring_h.length)
            f, y = basin_min(lambda z: max(fr(z), fh(z + dz)), y1, bg.ylo - min(dz, 0.0), bg.yhi - max(dz, 0.0))
            if np.isfinite(f):
                out.append(RingFit(ring, y0, y1, bg.girth(y), y, bg.girth(y1), f, ring_h, h, fh(y + dz)))
    crotches = [RingFit(SeamRing(seams, length), **kw) for seams, length, kw in crotch_fits(model, xe, body, found, bg)]
    return out + limbs + crotches


def _names(model, ring: SeamRing) -> str:
    """A ring named by its seams, or past 3 seams by the pieces it joins."""
    if len(ring.seams) <= 3:
        return " + ".join(f"'{model.seam_names[s]}'" for s in ring.seams)
    a, b = (", ".join(sorted(model.pieces[p].name for p in side)) for side in ring.pieces)
    return f"of the {len(ring.seams)} seams joining {a} to {b}"


def ring_warnings(model, fits: list[RingFit], tol: float = 0.01) -> list[str]:
    """One sentence per seam ring, or band between two, the body forces a length error above tol on
    (ring_fits)."""
    out = []
    flagged = {f.ring.seams for f in fits if f.forced > tol and f.lower is None}
    for f in fits:
        hem = f.lower is not None and not f.lower.seams
        if f.forced <= (HEM_TOL if hem else tol) or hem and f.ring.seams in flagged:
            continue
        pieces = sorted({model.pieces[int(p)].name for r in (f.ring, f.lower) if r for s in r.seams
                         for p in model.seam_pieces[s]})
        if f.limb == "crotch":
            what = _crotch_what(model, f, pieces)
        elif f.limb:
            what = _limb_what(model, f, pieces)
        elif f.lower is None:
            what = (f"the closed seam ring {_names(model, f.ring)} (pieces {', '.join(pieces)}) is "
                    f"{f.ring.length * 100:.1f} cm as sewn (each seam at its shorter side{_split(f.ring)}), but the "
                    f"body is at least {f.girth_min * 100:.1f} cm round at every height it can slide to (the least at "
                    f"y {f.y_min:.2f} m")
        elif not f.lower.seams:
            band = ", ".join(sorted(model.pieces[p].name for p in f.lower.pieces[0]))
            what = (f"the band of pieces {band} between the closed seam ring {_names(model, f.ring)} "
                    f"({f.ring.length * 100:.1f} cm) and its hem ({f.lower.length * 100:.1f} cm, "
                    f"{f.height * 100:.1f} cm away) fits the body best with its ring at y {f.y_min:.2f} m, where the "
                    f"body is {f.girth_min * 100:.1f} cm round ({f.forced_lower * 100:+.1f} % at its hem")
        else:
            what = (f"the band between the closed seam rings {_names(model, f.ring)} ({f.ring.length * 100:.1f} cm) "
                    f"and {_names(model, f.lower)} ({f.lower.length * 100:.1f} cm, {f.height * 100:.1f} cm below; "
                    f"pieces {', '.join(pieces)}) fits the body best with its upper ring at y {f.y_min:.2f} m, where "
                    f"the body is {f.girth_min * 100:.1f} cm round ({f.forced_lower * 100:+.1f} % at its lower ring")
        if f.limb == "crotch":
            out.append(f"fit: {what}: its fabric must stretch {f.forced * 100:.2f} % or more along it, so its front "
                       f"and back cannot meet under the body and its inseams' tops stay open: the pattern is too small "
                       f"for this body there")
            continue
        then = (f"held level its fabric must stretch {f.forced * 100:.2f} % or more at its ring or its hem wherever "
                f"it sits: woven, it pulls its seam long" if hem else
                f"held {'square to the ' + f.limb if f.limb else 'level'} it must stretch {f.forced * 100:.2f} % or "
                f"more wherever it sits (tilted a little less), "
                f"so its seam length error will not come under {tol * 100:.0f} %")
        out.append(f"fit: {what}; {f.girth_end * 100:.1f} cm where it ends, y {f.y1:.2f} m): {then}: "
                   f"the pattern is too small for this body there")
    return out


def _split(ring: SeamRing) -> str:
    """A note for a ring whose sides are both longer than it is sewn: the seams pair edges of
    different lengths (each side split differently round the ring)."""
    if min(ring.sides) <= ring.length * 1.005:
        return ""
    return (f"; its two sides' edges are {ring.sides[0] * 100:.1f} and {ring.sides[1] * 100:.1f} cm, but split "
            f"differently between its seams, each longer edge gathered to the shorter")


def _limb_what(model, f: RingFit, pieces: list[str]) -> str:
    """ring_warnings' account of a ring round a limb (engine.limbfit)."""
    lo, hi = f.reach
    end = "hand" if f.limb == "arm" else "foot"
    up, down = (f"{-lo * 100:.0f} cm" if np.isfinite(lo) else "any distance"), \
        (f"{hi * 100:.0f} cm" if np.isfinite(hi) else "any distance")
    held = f"the seams of its pieces let it go {up} up and {down} down the {f.limb} (towards the {end}) from where it ends"
    return (f"the closed seam ring {_names(model, f.ring)} (pieces {', '.join(pieces)}) round an {f.limb} is "
            f"{f.ring.length * 100:.1f} cm as sewn (each seam at its shorter side{_split(f.ring)}), but the {f.limb} "
            f"is at least {f.girth_min * 100:.1f} cm round wherever it can slide along it ({held}; the least "
            f"{f.y_min * 100:+.0f} cm from there")


def _crotch_what(model, f: RingFit, pieces: list[str]) -> str:
    """ring_warnings' account of a crotch too short for the body (engine.crotchfit)."""
    names = " + ".join(f"'{model.seam_names[s]}'" for s in f.ring.seams)
    return (f"the crotch {names} (pieces {', '.join(pieces)}), from the front of a closed seam ring "
            f"round the trunk down between the legs and up to its back, is {f.ring.length * 100:.1f} cm (each seam at "
            f"its shorter side), but the body is {f.girth_min * 100:.1f} cm from front to back under its crotch "
            f"(its convex section by the seam's plane) at the lowest the ring can slide to ({f.reach[1] * 100:.0f} cm "
            f"below where it ends, y {f.y1:.2f} m; {f.girth_end * 100:.1f} cm there)")
