"""A crotch too short for the body: the seams from a trunk ring down between the legs and up again
(a trouser's centre front and centre back) against the body's length there.

Why: a trouser's front and back crotch seams run from its waist seam down to the crotch point, where
the inseams start, and the front and back legs meet there under the body. If the two together are
shorter than the body is from the front of its waist, under the crotch, to the back (the rise too
short for the body), the crotch points cannot meet: held at the waist, the front and back lie pressed
into the crotch some centimetres apart and the inseams' tops stay open. GarmentCode's s018 jumpsuit
sews 25.2 + 28.0 cm crotch seams to a bodice that holds them at y 1.06 m, where GarmentCode's mean
body is 74 cm from front to back under its crotch (its sagittal section's convex hull): the run ends
with the inseams' tops 87 mm open, the fabric there 33 % long. No simulator closes that; the run says
so (a `fit:` warning) instead of leaving an open seam to be chased in the engine.

What is measured (crotch_fits, for each sewn ring round the trunk engine.seamrings found):
1. The crotch: a path of at most MAX_U_SEAMS seams, each between two pieces on one side of the ring,
   from one of the ring's garment points (engine.seamrings._meet) to another, through points off the
   ring, dipping at least U_DIP below its ends (where the run ended): a waist's centre front seam, the
   crotch point, the centre back seam (a side seam ends at a hem, a dart on its piece).
2. Its designed length: the sum of its seams' l_s.
3. The body's length under it: the body's cross-section by the vertical plane through the path's two
   ends, the part below their mean height, its convex hull (the fabric bridges hollows) less the chord
   at that height: the lower chain from front to back. The ring may slide down the trunk (a shorter
   rise fits lower): the least over the heights it reaches downwards from where it ended without
   passing a part of the trunk wider than there (engine.seamrings.basin_min's rule), LEVEL_STEP apart.
4. Its misfit: that length / the designed length - 1.
Diagnostic only: nothing in the run changes.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import shapely

from .ringfit import LEVEL_STEP, MeshSlicer

MAX_U_SEAMS = 4  # seams in a crotch path (a centre front and back seam, each in up to two parts)
RING_DROP_MAX = 0.3  # m: the ring's slide down the trunk is followed this far at most
U_DIP = 0.1  # m: a crotch's lowest garment point lies at least this far below its ends


def _nodes(model, xe: np.ndarray) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """(S, 2) garment point of each seam's first and last end, and each garment point's position
    (the mean of its end points where the run ended)."""
    from .seamlines import _ends, _garment_points
    ends = _ends(model)
    g = _garment_points(model, ends)
    G = np.array([[g[int(e[0])], g[int(e[1])]] for e in ends], np.int64).reshape(-1, 2)
    acc: dict[int, list] = {}
    for p, root in g.items():
        acc.setdefault(root, []).append(xe[p])
    return G, {k: np.mean(v, axis=0) for k, v in acc.items()}


def crotch_paths(model, ring, G: np.ndarray, pos: dict[int, np.ndarray]) -> list[tuple[tuple[int, ...], int, int]]:
    """(seams, first node, last node) of each crotch path below or above a ring (module docstring,
    step 1), each once."""
    sp = model.seam_pieces
    on_ring = {int(n) for s in ring.seams for n in G[s]}
    out, seen = [], set()
    for side in ring.pieces:
        inner = [t for t in range(len(sp)) if t not in ring.seams and sp[t][0] != sp[t][1]
                 and int(sp[t][0]) in side and int(sp[t][1]) in side]

        def walk(node: int, path: list[int], visited: set[int], start: int) -> None:
            for t in inner:
                if t in path or node not in G[t]:
                    continue
                nxt = int(G[t, 1] if G[t, 0] == node else G[t, 0])
                if nxt in visited:
                    continue
                if nxt in on_ring:
                    low = min((pos[n][1] for n in visited - {start}), default=np.inf)
                    if low < min(pos[start][1], pos[nxt][1]) - U_DIP and frozenset(path + [t]) not in seen:
                        seen.add(frozenset(path + [t]))
                        out.append((tuple(path + [t]), start, nxt))
                elif len(path) + 1 < MAX_U_SEAMS:
                    walk(nxt, path + [t], visited | {nxt}, start)

        for n in sorted(on_ring):
            walk(n, [], {n}, n)
    return out


def body_under(V: np.ndarray, F: np.ndarray, a: np.ndarray, b: np.ndarray) -> Callable[[float], float]:
    """The body's length under the points a and b (3,) held at a height (module docstring, step 3),
    as a function of that height (m; 0 where the vertical plane through them cuts none of it)."""
    u = np.array([b[0] - a[0], 0.0, b[2] - a[2]])
    if np.linalg.norm(u) < 1e-6:
        return lambda y: 0.0
    u /= np.linalg.norm(u)
    n = np.cross(u, [0.0, 1.0, 0.0])
    R = np.stack([u, n, [0.0, 1.0, 0.0]])  # section coordinates (along a-b, height)
    secs = [shapely.Polygon(p).buffer(0) for p in MeshSlicer(V @ R.T, F).sections(float(a @ n)) if len(p) >= 4]
    lo, hi = sorted((float(a @ u), float(b @ u)))

    def under(y_top: float) -> float:
        below = shapely.box(lo - 1.0, -10.0, hi + 1.0, y_top)
        parts = [g.intersection(below) for g in secs if g.intersects(below)]
        parts = [g for g in parts if not g.is_empty and g.bounds[3] >= y_top - LEVEL_STEP]  # the trunk, not a hand
        if not parts:
            return 0.0
        hull = shapely.unary_union(parts).convex_hull
        top = hull.intersection(shapely.LineString([(lo - 2.0, y_top - 1e-6), (hi + 2.0, y_top - 1e-6)]))
        return float(hull.length - top.length)
    return under


def crotch_fits(model, xe: np.ndarray, body, rings: list, bg) -> list[tuple[tuple[int, ...], float, dict]]:
    """(seams, designed length, engine.seamrings.RingFit's other fields) of every crotch path below
    or above the sewn trunk rings `rings` ((SeamRing, placed height, final height) each; module
    docstring); bg: the body's engine.ringfit.BodyGirth."""
    if not rings or len(model.seam_names) == 0:
        return []  # no sewn trunk ring, no crotch below it (and a seamless pattern has no seam ends)
    G, pos = _nodes(model, xe)
    out = []
    for ring, _, y1 in rings:
        g1 = bg.girth(y1)
        drops = [0.0]
        while y1 - (d := drops[-1] + LEVEL_STEP) > bg.ylo and 0 < bg.girth(y1 - d) <= g1 and d < RING_DROP_MAX:
            drops.append(d)  # how far down the trunk the ring can slide (basin_min's rule)
        for seams, first, last in crotch_paths(model, ring, G, pos):
            length = float(sum(model.pts.seam_ls[s] for s in seams))
            a, b = pos[first], pos[last]
            under = body_under(body.vertices, body.faces, a, b)
            y_top = 0.5 * (a[1] + b[1])
            u, d = min((under(y_top - d), d) for d in drops)
            if length <= 0.0 or u <= 0.0:
                continue
            out.append((tuple(seams), length, dict(y0=y1, y1=y1, girth_min=u, y_min=y_top - d, girth_end=under(y_top),
                                                   forced=u / length - 1.0, limb="crotch", reach=(0.0, d))))
    return out
